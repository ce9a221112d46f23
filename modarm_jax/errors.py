"""User-facing errors: everything a user's input can get wrong is a ModarmError."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["ModarmError", "LibraryError", "DesignError", "TaskError", "read_json"]


class ModarmError(Exception):
    """Base class of every error caused by user input (files, designs, tasks, arguments)."""


class LibraryError(ModarmError):
    """A module file or library folder is malformed (names the file, element and value)."""


class DesignError(ModarmError):
    """A design (sequence of module names) breaks the assembly rules."""


class TaskError(ModarmError):
    """A task file or task array is malformed (names the field and value)."""


def read_json(path: str | Path, error: type[ModarmError], prefix: str = "") -> Any:
    """Parse a user's JSON file; an unreadable file or broken JSON raises `error` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise error(f"{prefix}{path}: cannot read ({e})") from None
    except json.JSONDecodeError as e:
        raise error(f"{prefix}{path}: broken JSON ({e})") from None
