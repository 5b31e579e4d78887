"""Per-clip checks of in-the-wild footage (audio-video offset, shot cuts, identity switches)."""
