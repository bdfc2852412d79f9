"""Verlet neighbour lists for an unbounded domain, O(N) memory whatever the spread.

Grains are sorted by the key of their cell (edge = cutoff); each grain looks up the 27 cells
around it by binary search in the sorted keys, so no grid over the bounding box is ever
allocated. Only pairs i < j are kept, each grain's list sorted by j: the order of contacts, and so
of force sums, then depends only on which pairs touch, never on when the list was rebuilt.
"""
import math

import numpy as np
from numba import njit, prange

MAX_CELLS_PER_AXIS = 2_000_000  # keys stay inside int64 (2e6³ < 9.2e18): a spread of ~3 m at r = 0.76 µm


@njit(cache=True)
def _cell_keys(x, cutoff):
    n = x.shape[0]
    inv = 1.0 / cutoff
    c = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        for d in range(3):
            c[i, d] = int(math.floor(x[i, d] * inv))
    lo = np.empty(3, dtype=np.int64)
    ext = np.empty(3, dtype=np.int64)
    for d in range(3):
        lo[d] = c[:, d].min() - 1
        ext[d] = c[:, d].max() - lo[d] + 2
    ok = ext[0] < MAX_CELLS_PER_AXIS and ext[1] < MAX_CELLS_PER_AXIS and ext[2] < MAX_CELLS_PER_AXIS
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = ((c[i, 0] - lo[0]) * ext[1] + (c[i, 1] - lo[1])) * ext[2] + (c[i, 2] - lo[2])
    return keys, ext, ok


@njit(cache=True, parallel=True)
def _scan(x, cutoff, keys, order, skeys, ext, start, out, count_only):
    n = x.shape[0]
    c2 = cutoff * cutoff
    for i in prange(n):
        k0 = keys[i]
        m = 0
        pos = start[i]
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    k = k0 + (ox * ext[1] + oy) * ext[2] + oz
                    p = np.searchsorted(skeys, k)
                    while p < n and skeys[p] == k:
                        j = order[p]
                        p += 1
                        if j <= i:
                            continue
                        dx = x[j, 0] - x[i, 0]
                        dy = x[j, 1] - x[i, 1]
                        dz = x[j, 2] - x[i, 2]
                        if dx * dx + dy * dy + dz * dz < c2:
                            if not count_only:
                                # insertion sort by j keeps each list canonical
                                q = pos + m
                                while q > pos and out[q - 1] > j:
                                    out[q] = out[q - 1]
                                    q -= 1
                                out[q] = j
                            m += 1
        if count_only:
            start[i + 1] = m


def build_neighbors(x, cutoff):
    """Half neighbour list (i < j, |x_j − x_i| < cutoff) as CSR: (start[N+1], index[M])."""
    n = x.shape[0]
    keys, ext, ok = _cell_keys(x, cutoff)
    if not ok:
        raise FloatingPointError("grains spread over more than 2e6 neighbour cells along one axis")
    order = np.argsort(keys, kind="mergesort")
    skeys = keys[order]
    start = np.zeros(n + 1, dtype=np.int64)
    dummy = np.empty(0, dtype=np.int64)
    _scan(x, cutoff, keys, order, skeys, ext, start, dummy, True)
    np.cumsum(start, out=start)
    index = np.empty(start[-1], dtype=np.int64)
    _scan(x, cutoff, keys, order, skeys, ext, start, index, False)
    return start, index


@njit(cache=True, parallel=True)
def transfer_springs(old_start, old_index, old_springs, new_start, new_index, new_springs):
    """Carry contact history from an old list to a new one (both sorted by j per grain)."""
    n = new_start.shape[0] - 1
    for i in prange(n):
        p = old_start[i]
        pe = old_start[i + 1]
        for q in range(new_start[i], new_start[i + 1]):
            j = new_index[q]
            while p < pe and old_index[p] < j:
                p += 1
            if p < pe and old_index[p] == j:
                for c in range(new_springs.shape[1]):
                    new_springs[q, c] = old_springs[p, c]
            else:
                for c in range(new_springs.shape[1]):
                    new_springs[q, c] = 0.0
