"""Numerics of dustcollide: numba functions over structure-of-arrays grain state.

May import schemas/ (to read a Material or a Shape); never campaign/.
"""
import hashlib
import os
import sys
from pathlib import Path

KERNEL_VERSION = "1"


def _numba_cache_dir() -> str:
    """numba's on-disk cache keyed by the hash of all kernel sources.

    numba checks only a function's own file before reusing its cache, so an edit of contact.py
    would leave integrate.py's compiled force loop stale; one folder per source hash cannot.
    """
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(here.glob("*.py")):
        h.update(f.name.encode() + f.read_bytes())
    return str(here / "__pycache__" / f"numba-{h.hexdigest()[:16]}")


if "DUSTCOLLIDE_KEEP_NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()   # inherited by worker processes
    if "numba" in sys.modules:
        import numba
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
