"""Media I/O: streaming video decode and audio features."""
