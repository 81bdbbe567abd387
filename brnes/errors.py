"""The project's exceptions: one root, narrow subclasses (as Gymnasium's ``error.py``).

Every error a user can cause derives from :class:`BrnesError`. The library names the
*field* an error concerns (a config field such as ``fraction``, or a settings field such
as ``min_agents`` or ``out``), never a command-line flag: only the CLI maps fields to the
flags a user typed (``brnes.cli.options.FLAG_OF_FIELD``), so a sweep worker that was given
no ``--out`` never says "--out". Anything else that escapes is a bug, and the CLI says so.
"""

from __future__ import annotations

from typing import Any


class BrnesError(Exception):
    """Root of every error BRNES raises on purpose.

    ``field``, when set, names the config or settings field the error concerns; ``message``
    is the text without it. ``str(error)`` is ``"<field>: <message>"``.
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuilt from message and field whatever a subclass's __init__ takes, so an error raised in
        # a sweep's worker process reaches the parent as itself (not as a broken process pool).
        return (_rebuild, (type(self), self.message, self.field))


def _rebuild(cls: type[BrnesError], message: str, field: str | None) -> BrnesError:
    error = cls.__new__(cls)
    BrnesError.__init__(error, message, field=field)
    return error


class ConfigError(BrnesError, ValueError):
    """A run configuration value is outside its allowed range (``field`` names it)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message, field=field)


class SettingsError(BrnesError, ValueError):
    """A setting of a command or daemon that is not part of the run's config is invalid.

    For example ``min_agents``, ``target``, ``strategy``, ``queries_per_step``, ``workers``.
    """


class OptionError(BrnesError):
    """A command-line option is invalid; raised by the CLI itself, so the message already names the flag."""
