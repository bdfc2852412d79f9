"""Atomic files: write to a temporary name in the same folder, fsync, then rename.

A kill at any moment leaves either the old file or the new one, never half of one.
"""
from __future__ import annotations

import contextlib
import os
import re
import tempfile


def _partial_prefix(name: str) -> str:
    """The start of the temporary name under which atomic_file writes `name`."""
    return f".{name}-"


@contextlib.contextmanager
def atomic_file(path, mode: str = "wb"):
    """`with atomic_file(p) as fh: ...` writes p all at once, or not at all."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=_partial_prefix(os.path.basename(path)))
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_partial_files(folder, names) -> None:
    """Delete the temporary files that atomic_file's writes of these names, cut short by a kill,
    left in folder (".<name>-" and mkstemp's 8 characters). Only where no other process writes
    them meanwhile (a run's own folder while it runs)."""
    prefixes = tuple(_partial_prefix(name) for name in names)
    for entry in os.scandir(folder):
        start = next((p for p in prefixes if entry.name.startswith(p)), None)
        if (start is not None and re.fullmatch(r"[a-z0-9_]{8}", entry.name[len(start):])
                and entry.is_file()):
            os.unlink(entry.path)
