"""Errors meant for users: each names the problem and the fix.

The CLI prints a :class:`BeerpongError` as one clear message (no traceback)
and exits with status 2.  Library code raises them for user mistakes (a bad
file, an unknown plugin name, a wrong hyperparameter); programming errors stay
ordinary exceptions.
"""

from __future__ import annotations

__all__ = ["BeerpongError", "StoreError", "PluginError", "ConfigError", "BeerpongWarning"]


class BeerpongError(Exception):
    """A user-facing error: ``problem`` says what is wrong, ``fix`` what to do."""

    def __init__(self, problem: str, fix: str | None = None) -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(problem if fix is None else f"{problem}\n  fix: {fix}")


class StoreError(BeerpongError):
    """A rollout store (HDF5 file) cannot be read or written as asked."""


class PluginError(BeerpongError):
    """A plugin is missing, duplicated or broken."""


class ConfigError(BeerpongError, ValueError):
    """A bad option, hyperparameter or parameter vector."""


class BeerpongWarning(UserWarning):
    """Something a user should know that is no error (a plugin skipped, a worker process replaced): ``bp`` prints
    it as one ``warning: ...`` line."""
