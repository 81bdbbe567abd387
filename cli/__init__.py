"""The ``brnes`` command line (Typer)."""
