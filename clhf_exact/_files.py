"""Atomic file writes: a reader sees the old file or the complete new one, never half a file.

Every save of the package goes through here. The content goes to a temporary file in the same folder, is flushed
to disk, and is renamed over the target (``os.replace`` is atomic on one filesystem); on any failure, including an
interrupt, the temporary file is removed. Temporary names start with ``.`` and end with :data:`TEMPORARY_SUFFIX`,
so :func:`remove_stale_temporaries` can clean what a killed process left behind.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

TEMPORARY_SUFFIX = ".tmp"


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> Path:
    """Create or replace ``path`` atomically with what ``write(handle)`` writes to a binary handle."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(
        dir=path.parent, prefix=f".{_shortened(path.name)}.", suffix=TEMPORARY_SUFFIX
    )
    try:
        # mkstemp creates 0600; a saved file should get the permissions an ordinary open() would give it.
        os.chmod(temporary, 0o666 & ~_umask())
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


#: At most this many bytes of the target's name go into its temporary name: with the dots, mkstemp's 8 random
#: characters and :data:`TEMPORARY_SUFFIX` it stays within the 255-byte file names of common filesystems, so that
#: any name legal for the target is legal for its temporary.
_NAME_BYTES = 200


def _shortened(name: str) -> str:
    """``name`` cut to at most :data:`_NAME_BYTES` bytes in the filesystem encoding (never inside a character)."""
    while len(os.fsencode(name)) > _NAME_BYTES:
        name = name[:-1]
    return name


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Create or replace ``path`` atomically with ``data``."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Create or replace ``path`` atomically with ``text`` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(
    path: str | os.PathLike[str], content: Any, *, indent: int | None = 1, allow_nan: bool = False
) -> Path:
    """Create or replace ``path`` atomically with ``content`` as JSON (insertion order kept; NaN refused unless allowed)."""
    return atomic_write_text(path, json.dumps(content, indent=indent, allow_nan=allow_nan))


def remove_stale_temporaries(folder: str | os.PathLike[str], *, older_than: float = 0.0) -> list[Path]:
    """Delete the temporary files of :func:`atomic_write` in ``folder`` (not recursive) older than ``older_than`` s."""
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    now = time.time()
    for candidate in folder.glob(f".*{TEMPORARY_SUFFIX}"):
        try:
            if now - candidate.stat().st_mtime >= older_than:
                candidate.unlink()
                removed.append(candidate)
        except FileNotFoundError:
            continue
    return removed
