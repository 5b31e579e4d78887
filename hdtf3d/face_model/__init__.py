"""FLAME-format face models: loaders, the LBS forward pass (numpy + torch), landmark embeddings."""
