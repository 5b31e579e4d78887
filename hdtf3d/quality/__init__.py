"""Per-clip checks of in-the-wild footage (audio-video offset; shots, identity and plausibility to come)."""
