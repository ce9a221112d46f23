"""User-facing errors: everything a user's input can get wrong is a ModarmError."""

from __future__ import annotations

__all__ = [
    "ModarmError",
    "LibraryError",
    "DesignError",
    "TaskError",
    "WorkspaceError",
    "ConfigError",
]


class ModarmError(Exception):
    """Base class of every error caused by user input (files, designs, tasks, arguments)."""


class LibraryError(ModarmError):
    """A module file or library folder is malformed (names the file, element and value)."""


class DesignError(ModarmError):
    """A design (sequence of module names) breaks the assembly rules."""


class TaskError(ModarmError):
    """A task file or task array is malformed (names the field and value)."""


class WorkspaceError(ModarmError):
    """Bad input to the reachability evaluation (names the field and value)."""


class ConfigError(ModarmError, ValueError):
    """A training setting (TrainConfig, HParams) out of range (names the field and value); a
    ValueError too, as dataclasses.replace callers expect."""
