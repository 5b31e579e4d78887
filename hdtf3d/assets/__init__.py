"""Model assets: the search-path registry (``registry``), demo builders and the bundled ``demo/`` folder."""
