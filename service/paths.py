"""Checks of output paths made before any work: a command must not end in a traceback after
its simulations because the place it writes to cannot take the file or folder."""

from __future__ import annotations

import os
from pathlib import Path


def _parent_problem(path: Path) -> str | None:
    """Why the missing folders above ``path`` cannot be made (the first existing one is a
    file, or cannot be written in), or None."""
    first = next((p for p in path.parents if p.exists()), None)
    if first is None:
        return None
    if not first.is_dir():
        return f"{first} is not a folder"
    if not os.access(first, os.W_OK | os.X_OK):
        return f"cannot write in {first}"
    return None


def unwritable_file(path: Path, *, append: bool = False) -> str | None:
    """Why a file cannot be written at ``path``, or None: a folder there, a parent that is a
    file or cannot be written in. Files are written to a temporary file in their folder and
    renamed into place, so an existing file needs a writable folder; one appended to
    (``append``) needs to be writable itself."""
    if path.is_dir():
        return "is a folder; name the output file"
    if path.exists():
        if append:
            return None if os.access(path, os.W_OK) else "the file cannot be appended to"
        folder = path.parent
        return None if os.access(folder, os.W_OK | os.X_OK) else f"cannot write in {folder}"
    return _parent_problem(path)


def unusable_folder(path: Path) -> str | None:
    """Why ``path`` cannot be an output folder (it is a file, or cannot be made), or None."""
    if path.exists():
        return None if path.is_dir() else "exists and is not a folder"
    why = _parent_problem(path)
    return f"cannot be made: {why}" if why else None
