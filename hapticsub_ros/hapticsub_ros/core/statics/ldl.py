"""Sparse LDL^T factorisation of a symmetric matrix with a fixed pattern (numba).

The calibration factorises the Hessian of one press problem hundreds of times: the same
sparsity each time, new values. SuperLU (scipy.sparse.linalg.splu) redoes its ordering and
its symbolic analysis on every call, which on these meshes (600-1300 unknowns) costs ten
times the arithmetic. Here the ordering (SuperLU's minimum degree on A + A^T, computed once)
and the symbolic analysis (elimination tree, column counts of L) are done once per pattern;
each factorisation is then the up-looking numeric LDL^T of T. A. Davis, "Algorithm 849: A
concise sparse Cholesky factorization package", ACM TOMS 31(4), 2005 (the algorithm; this is
an independent implementation).

No pivoting: the factorisation is meant for symmetric positive definite matrices, where it
is stable. Its pivots D give the matrix's inertia (Sylvester's law): `positive` is True
exactly when every pivot is > 0, i.e. the matrix is positive definite. A matrix that is not
is reported as such (positive False) and must not be solved with.
"""
import numpy as np
import numba as nb
import scipy.sparse.linalg as spla

from hapticsub_ros.core.jit import CACHE


@nb.njit(**CACHE)
def _symbolic(ap, ai, perm, pinv, lp, parent, lnz, flag):
    """Elimination tree `parent` and column counts `lnz` of L for P A P^T; fills lp."""
    n = perm.shape[0]
    for k in range(n):
        parent[k] = -1
        flag[k] = k
        lnz[k] = 0
        kk = perm[k]
        for p in range(ap[kk], ap[kk + 1]):
            i = pinv[ai[p]]
            if i < k:
                while flag[i] != k:
                    if parent[i] == -1:
                        parent[i] = k
                    lnz[i] += 1
                    flag[i] = k
                    i = parent[i]
    lp[0] = 0
    for k in range(n):
        lp[k + 1] = lp[k] + lnz[k]


@nb.njit(**CACHE)
def _numeric(structure, ax, factors, work):
    """Numeric LDL^T of P A P^T (up-looking, row k of L from a sparse triangular solve):
    `structure` = (ap, ai, perm, pinv, lp, parent) of the pattern, `ax` A's values, the
    factors (li, lx, d) filled, `work` = (lnz, y, pattern, flag). Returns the count of
    pivots d[k] <= 0 (0: positive definite)."""
    ap, ai, perm, pinv, lp, parent = structure
    li, lx, d = factors
    lnz, y, pattern, flag = work
    n = perm.shape[0]
    bad = 0
    for k in range(n):
        y[k] = 0.0
        top = n
        flag[k] = k
        lnz[k] = 0
        kk = perm[k]
        for p in range(ap[kk], ap[kk + 1]):
            i = pinv[ai[p]]
            if i <= k:
                y[i] += ax[p]
                length = 0
                while flag[i] != k:
                    pattern[length] = i
                    length += 1
                    flag[i] = k
                    i = parent[i]
                while length > 0:
                    top -= 1
                    length -= 1
                    pattern[top] = pattern[length]
        d[k] = y[k]
        y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            p2 = lp[i] + lnz[i]
            for p in range(lp[i], p2):
                y[li[p]] -= lx[p] * yi
            l_ki = yi / d[i]
            d[k] -= l_ki * yi
            li[p2] = k
            lx[p2] = l_ki
            lnz[i] += 1
        if not d[k] > 0.0:
            bad += 1
            if d[k] == 0.0:
                return n   # exactly singular: nothing more can be computed
    return bad


@nb.njit(**CACHE)
def _solve(perm, lp, li, lx, d, b, out):
    """out = A^-1 b from the factors of P A P^T."""
    n = perm.shape[0]
    x = np.empty(n)
    for k in range(n):
        x[k] = b[perm[k]]
    for j in range(n):
        xj = x[j]
        for p in range(lp[j], lp[j + 1]):
            x[li[p]] -= lx[p] * xj
    for j in range(n):
        x[j] /= d[j]
    for j in range(n - 1, -1, -1):
        s = x[j]
        for p in range(lp[j], lp[j + 1]):
            s -= lx[p] * x[li[p]]
        x[j] = s
    for k in range(n):
        out[perm[k]] = x[k]


class LdlPattern:
    """The ordering and symbolic factorisation of one symmetric sparsity pattern.

    Parameters
    ----------
    matrix : scipy.sparse matrix (n, n)
        Symmetric, both triangles stored, with the pattern every later matrix has (its
        values only serve the ordering's analysis).
    """

    def __init__(self, matrix):
        a = matrix.tocsc()
        a.sort_indices()
        self.n = a.shape[0]
        self.indptr = a.indptr.astype(np.int64)
        self.indices = a.indices.astype(np.int64)
        ordering = spla.splu(a, permc_spec='MMD_AT_PLUS_A', diag_pivot_thresh=0.0,
                             options={'SymmetricMode': True}).perm_c
        # SuperLU's perm_c and its inverse: keep whichever convention fills L less.
        best = None
        for perm in (np.asarray(ordering, dtype=np.int64),
                     np.argsort(ordering).astype(np.int64)):
            lp, parent, lnz = self._analyse(perm)
            if best is None or lp[-1] < best[1][-1]:
                best = (perm, lp, parent)
        self.perm, self.lp, self.parent = best
        self.pinv = np.argsort(self.perm).astype(np.int64)
        self.nnz_l = int(self.lp[-1])

    def _analyse(self, perm):
        n = self.n
        lp = np.zeros(n + 1, dtype=np.int64)
        parent = np.zeros(n, dtype=np.int64)
        lnz = np.zeros(n, dtype=np.int64)
        _symbolic(self.indptr, self.indices, perm, np.argsort(perm).astype(np.int64), lp,
                  parent, lnz, np.zeros(n, dtype=np.int64))
        return lp, parent, lnz

    def factor(self, matrix):
        """The Ldl factors of `matrix` (this pattern's, CSC with sorted indices)."""
        return Ldl(self, np.ascontiguousarray(matrix.data, dtype=np.float64))


class Ldl:
    """LDL^T factors of one matrix: `positive` (positive definite), `solve(b)`."""

    def __init__(self, pattern, values):
        n = pattern.n
        self.pattern = pattern
        self.li = np.empty(pattern.nnz_l, dtype=np.int64)
        self.lx = np.empty(pattern.nnz_l)
        self.d = np.empty(n)
        structure = (pattern.indptr, pattern.indices, pattern.perm, pattern.pinv, pattern.lp,
                     pattern.parent)
        work = (np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n, dtype=np.int64),
                np.full(n, -1, dtype=np.int64))
        self.non_positive = _numeric(structure, values, (self.li, self.lx, self.d), work)
        self.positive = self.non_positive == 0

    def solve(self, b):
        """A^-1 b for (n,) `b` (only for a positive definite matrix)."""
        if not self.positive:
            raise ValueError('the matrix is not positive definite')
        out = np.empty(self.pattern.n)
        p = self.pattern
        _solve(p.perm, p.lp, self.li, self.lx, self.d,
               np.ascontiguousarray(b, dtype=np.float64), out)
        return out
