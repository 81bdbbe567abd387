"""Run records on disk: the run folder every run leaves behind (STYLE.md 7)."""
