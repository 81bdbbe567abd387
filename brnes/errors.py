"""The project's exceptions: one root, narrow subclasses (as Gymnasium's ``error.py``)."""

from __future__ import annotations


class BrnesError(Exception):
    """Root of every error BRNES raises on purpose."""


class ConfigError(BrnesError, ValueError):
    """A configuration value is outside its allowed range.

    ``field`` names the offending field (the CLI maps it to its option name), so the
    message a user sees says exactly what to change.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message
