"""A small linear solve as plain scalar code: LU with partial pivoting of a bordered block-diagonal matrix, for the
two-track model's Newton iteration matrix. The kernels call it compiled and interpreted alike (``dbc.base.jit``), so
both give the same bits, which a LAPACK call would not promise (numpy and numba link different builds).

The matrix's first nb * bs rows and columns are nb diagonal blocks of bs (zero between blocks: a wheel's states
do not touch another wheel's), the rest a dense border (the body's states, which touch everything). Pivots are
sought within a block, so the zeros stay zero and the work grows with the blocks, not with the matrix: a fifth
of a dense LU's for the car's 4 blocks of 3 and border of 5. nb = 0 is a dense LU.
"""

from __future__ import annotations


def lu_factor(a, piv, nb: int, bs: int) -> bool:
    """Factor the n x n array a in place into L (unit, below the diagonal) and U, rows swapped as piv (n,) records;
    a is nb diagonal blocks of bs and a border (module docstring). Returns False if a is singular."""
    n = a.shape[0]
    m = nb * bs  # where the border starts
    for k in range(n):
        hi = (k // bs + 1) * bs if k < m else n  # the rows of k's block: the only ones above the border in column k
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, hi):
            if abs(a[i, k]) > big:
                p, big = i, abs(a[i, k])
        if big == 0.0:
            return False
        piv[k] = p
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        inv = 1.0 / a[k, k]
        # the rows below k that are not zero in column k (its block's and, for a block column, the border's), and
        # the columns right of k that are not zero in row k (the same sets)
        for part in range(2 if k < m else 1):
            r0, r1 = (k + 1, hi) if part == 0 else (m, n)
            for i in range(r0, r1):
                f = a[i, k] * inv
                a[i, k] = f
                if f != 0.0:
                    for j in range(k + 1, hi):
                        a[i, j] -= f * a[k, j]
                    if k < m:
                        for j in range(m, n):
                            a[i, j] -= f * a[k, j]
    return True


def lu_solve(lu, piv, b, nb: int, bs: int) -> None:
    """Solve A x = b in place of b (n,), with lu and piv from ``lu_factor`` of A (nb blocks of bs)."""
    # block by block rather than a row's block from its index: the same operations in the same order, without an
    # integer division per row (the car's Newton iteration solves one of these per iteration)
    n = lu.shape[0]
    m = nb * bs
    for k in range(n):
        p = piv[k]
        if p != k:
            b[k], b[p] = b[p], b[k]
    for blk in range(nb):  # L y = P b: a block's rows reach back within their block only
        lo = blk * bs
        for i in range(lo + 1, lo + bs):
            s = b[i]
            for j in range(lo, i):
                s -= lu[i, j] * b[j]
            b[i] = s
    for i in range(m, n):  # ... the border's, to every column before them
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, m - 1, -1):  # U x = y: the border first
        s = b[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]
    for blk in range(nb - 1, -1, -1):  # then each block, from its own columns and the border's
        lo, hi = blk * bs, (blk + 1) * bs
        for i in range(hi - 1, lo - 1, -1):
            s = b[i]
            for j in range(i + 1, hi):
                s -= lu[i, j] * b[j]
            for j in range(m, n):
                s -= lu[i, j] * b[j]
            b[i] = s / lu[i, i]
