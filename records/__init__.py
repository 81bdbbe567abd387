"""Run records on disk: the run folder every run leaves behind (docs/design.md section 1)."""
