"""Verlet neighbour lists for an unbounded domain, O(N) memory whatever the spread.

Grains are sorted by the key of their cell (edge = cutoff); the occupied cells go into an
open-addressing hash table (key → run of grains in sorted order), so each grain finds the 27 cells
around it in O(1) and no grid over the bounding box is ever allocated. Only pairs i < j are kept,
each grain's list sorted by j: the order of contacts, and so of force sums, then depends only on
which pairs touch, never on when the list was rebuilt.
"""
import math

import numpy as np
from numba import njit, prange

NEIGHBOR_ROW = 16  # entries per grain in the one-scan build; a grain with more makes it scan twice
MAX_CELLS_PER_AXIS = 2_000_000  # keys stay inside int64 (2e6³ < 9.2e18): a spread of ~3 m at r = 0.76 µm


@njit(cache=True, error_model="numpy")
def _cells(x, cutoff):
    """Cell key per grain, the sorted order, and a hash table of the occupied cells."""
    n = x.shape[0]
    inv = 1.0 / cutoff
    c = np.empty((n, 3), dtype=np.int64)
    lo = np.full(3, np.iinfo(np.int64).max)
    hi = np.full(3, np.iinfo(np.int64).min)
    for i in range(n):
        for d in range(3):
            k = int(math.floor(x[i, d] * inv))
            c[i, d] = k
            lo[d] = min(lo[d], k)
            hi[d] = max(hi[d], k)
    ext = np.empty(3, dtype=np.int64)
    for d in range(3):
        lo[d] -= 1
        ext[d] = hi[d] - lo[d] + 2
    ok = ext[0] < MAX_CELLS_PER_AXIS and ext[1] < MAX_CELLS_PER_AXIS and ext[2] < MAX_CELLS_PER_AXIS
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = ((c[i, 0] - lo[0]) * ext[1] + (c[i, 1] - lo[1])) * ext[2] + (c[i, 2] - lo[2])
    order = np.argsort(keys, kind="mergesort")
    size = 1
    while size < 2 * n + 2:
        size *= 2
    table = np.zeros((size, 3), dtype=np.int64)  # key, first and end of its run: one cache line
    table[:, 0] = -1
    p = 0
    while p < n:
        k = keys[order[p]]
        e = p + 1
        while e < n and keys[order[e]] == k:
            e += 1
        h = _slot(k, size)
        while table[h, 0] != -1:
            h = (h + 1) & (size - 1)
        table[h, 0] = k
        table[h, 1] = p
        table[h, 2] = e
        p = e
    return keys, order, ext, ok, table


@njit(cache=True, inline="always")
def _slot(k, size):
    return ((k * 0x9E3779B97F4A7C15) >> 17) & (size - 1)


@njit(cache=True, parallel=True, error_model="numpy")
def _scan(x, cutoff, keys, order, ext, table, first, limit, out, count):
    """Grain i's neighbours j > i, sorted by j, into out[first[i]:], at most `limit` of them;
    count[i + 1] = how many it has."""
    n = x.shape[0]
    c2 = cutoff * cutoff
    size = table.shape[0]
    for i in prange(n):
        k0 = keys[i]
        m = 0
        pos = first[i]
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    k = k0 + (ox * ext[1] + oy) * ext[2] + oz
                    h = _slot(k, size)
                    while table[h, 0] != -1 and table[h, 0] != k:
                        h = (h + 1) & (size - 1)
                    if table[h, 0] == -1:
                        continue
                    for p in range(table[h, 1], table[h, 2]):
                        j = order[p]
                        if j <= i:
                            continue
                        dx = x[j, 0] - x[i, 0]
                        dy = x[j, 1] - x[i, 1]
                        dz = x[j, 2] - x[i, 2]
                        if dx * dx + dy * dy + dz * dz < c2:
                            if m < limit:
                                # insertion sort by j keeps each list canonical
                                q = pos + m
                                while q > pos and out[q - 1] > j:
                                    out[q] = out[q - 1]
                                    q -= 1
                                out[q] = j
                            m += 1
        count[i + 1] = m


@njit(cache=True, parallel=True)
def _compact(rows, cap, start, index):
    for i in prange(start.shape[0] - 1):
        for m in range(start[i + 1] - start[i]):
            index[start[i] + m] = rows[i * cap + m]


def build_neighbors(x, cutoff):
    """Half neighbour list (i < j, |x_j − x_i| < cutoff) as CSR: (start[N+1], index[M]).

    One scan into rows of NEIGHBOR_ROW entries per grain, then compacted; only if some grain has
    more does a second scan fill the exact CSR."""
    n = x.shape[0]
    keys, order, ext, ok, table = _cells(x, cutoff)
    if not ok:
        raise FloatingPointError("grains spread over more than 2e6 neighbour cells along one axis")
    cap = NEIGHBOR_ROW
    start = np.zeros(n + 1, dtype=np.int64)
    rows = np.empty(n * cap, dtype=np.int64)
    _scan(x, cutoff, keys, order, ext, table, np.arange(0, n * cap, cap), cap, rows, start)
    full = n > 0 and start.max() > cap
    np.cumsum(start, out=start)
    index = np.empty(start[-1], dtype=np.int64)
    if full:
        _scan(x, cutoff, keys, order, ext, table, start[:-1].copy(), n + 1, index,
              np.zeros(n + 1, dtype=np.int64))
    else:
        _compact(rows, cap, start, index)
    return start, index


@njit(cache=True)
def cross_entries(start, index, bounds):
    """The cross entries of grains split into chunks (bounds[k]..bounds[k+1]): those whose j lies
    in a later chunk than i. Returns, for each grain j, its cross entries q in ascending q (so
    ascending i), as CSR (rstart[N+1], rindex); and all of them in ascending q, entry xq[e] of
    grain xi[e], chunk k's from cstart[k] to cstart[k + 1]."""
    n = start.shape[0] - 1
    chunk_end = np.empty(n, dtype=np.int64)
    for k in range(bounds.shape[0] - 1):
        chunk_end[bounds[k]:bounds[k + 1]] = bounds[k + 1]
    rstart = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        for q in range(start[i], start[i + 1]):
            if index[q] >= chunk_end[i]:
                rstart[index[q] + 1] += 1
    for g in range(n):
        rstart[g + 1] += rstart[g]
    fill = rstart[:-1].copy()
    rindex = np.empty(rstart[n], dtype=np.int64)
    xq = np.empty(rstart[n], dtype=np.int64)
    xi = np.empty(rstart[n], dtype=np.int64)
    cstart = np.zeros(bounds.shape[0], dtype=np.int64)
    e = 0
    for k in range(bounds.shape[0] - 1):  # chunks are consecutive ranges of i
        cstart[k] = e
        for i in range(bounds[k], bounds[k + 1]):
            for q in range(start[i], start[i + 1]):
                j = index[q]
                if j >= chunk_end[i]:
                    rindex[fill[j]] = q
                    fill[j] += 1
                    xq[e] = q
                    xi[e] = i
                    e += 1
    cstart[-1] = e
    return rstart, rindex, cstart, xi, xq


def spatial_order(x, cell):
    """A permutation that puts grains of the same cell (edge `cell`) next to each other in memory.

    Grains built by random attachment have random neighbours in index space; sorting them once
    by cell key makes the force loop's memory accesses local. Physics does not depend on it.
    """
    keys, order, *_ = _cells(np.ascontiguousarray(x, dtype=np.float64), cell)
    return order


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
