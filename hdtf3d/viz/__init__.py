"""Visual QA: overlay drawing (render) and per-clip plots + static HTML (report)."""
