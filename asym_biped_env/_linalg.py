"""Small dense linear algebra for the compiled kernels (in place, no allocation, no LAPACK).

The systems of a walking step are tiny (8 x 8 mass matrices, the 6 x 6 decoupling matrix,
2 x 2 zero-dynamics rows), so straight loops beat a LAPACK call and its allocations. A
singular or non-finite system is reported by the return value, never by an exception.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import jit

__all__ = ["cholesky_solve", "lu_solve", "smallest_singular_value"]

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place


@jit
def cholesky_solve(A: _Array, B: _Array) -> bool:
    """Solve A X = B for symmetric positive definite A (n, n), B (n, k), both overwritten:
    A by its Cholesky factor (with the reciprocals of its diagonal on the diagonal), B by X.
    Returns False if A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:  # also catches NaN
            return False
        inv_ljj = 1.0 / np.sqrt(s)  # one division per column, not one per entry
        A[j, j] = inv_ljj
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * inv_ljj
    for c in range(B.shape[1]):
        for i in range(n):  # L y = b
            s = B[i, c]
            for k in range(i):
                s -= A[i, k] * B[k, c]
            B[i, c] = s * A[i, i]
        for i in range(n - 1, -1, -1):  # L^T x = y
            s = B[i, c]
            for k in range(i + 1, n):
                s -= A[k, i] * B[k, c]
            B[i, c] = s * A[i, i]
    return True


@jit
def lu_solve(A: _Array, b: _Array) -> bool:
    """Solve A x = b, A (n, n) and b (n,) overwritten (b by x), by Gaussian elimination with
    partial pivoting. Returns False if a pivot is zero or not finite (A singular)."""
    n = A.shape[0]
    for j in range(n):
        p = j
        for i in range(j + 1, n):
            if abs(A[i, j]) > abs(A[p, j]):
                p = i
        pivot = A[p, j]
        if not (np.isfinite(pivot) and pivot != 0.0):
            return False
        if p != j:
            for k in range(n):
                A[j, k], A[p, k] = A[p, k], A[j, k]
            b[j], b[p] = b[p], b[j]
        for i in range(j + 1, n):
            factor = A[i, j] / pivot
            if factor != 0.0:
                for k in range(j + 1, n):
                    A[i, k] -= factor * A[j, k]
                b[i] -= factor * b[j]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= A[i, k] * b[k]
        b[i] = s / A[i, i]
    return True


@jit
def singular_values_exceed(A: _Array, bound: float, G: _Array) -> bool:
    """True when every singular value of A (m, n), m >= n, exceeds ``bound``: then and only
    then is A^T A - bound^2 I positive definite, which its Cholesky factorisation decides.
    G (n, n) is scratch. Exact up to rounding in A^T A (about 1e-16 ||A||^2 / bound), for
    entries that do not underflow when squared."""
    m, n = A.shape
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(m):
                s += A[k, i] * A[k, j]
            G[i, j] = s
        G[i, i] -= bound * bound
    for j in range(n):
        d = G[j, j]
        for k in range(j):
            d -= G[j, k] * G[j, k]
        if not d > 0.0:  # also NaN
            return False
        d = np.sqrt(d)
        G[j, j] = d
        for i in range(j + 1, n):
            s = G[i, j]
            for k in range(j):
                s -= G[i, k] * G[j, k]
            G[i, j] = s / d
    return True


@jit
def smallest_singular_value(A: _Array) -> float:
    """The smallest singular value of A (m, n), m >= n, overwritten; 0 if A is not finite.

    One-sided Jacobi (Hestenes 1958; Demmel & Veselic 1992): plane rotations of column pairs
    until all columns are orthogonal to working precision; the singular values are then the
    column norms, each to high relative accuracy.
    """
    m, n = A.shape
    for i in range(m):
        for j in range(n):
            if not np.isfinite(A[i, j]):
                return 0.0
    for _ in range(60):  # sweeps; a handful suffice
        rotated = False
        for j in range(n - 1):
            for k in range(j + 1, n):
                alpha = beta = gamma = 0.0
                for i in range(m):
                    alpha += A[i, j] * A[i, j]
                    beta += A[i, k] * A[i, k]
                    gamma += A[i, j] * A[i, k]
                if gamma * gamma <= 1e-24 * alpha * beta:  # orthogonal to 1e-12: sigma to ~1e-12
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = np.sign(zeta) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta)) if zeta != 0.0 else 1.0
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for i in range(m):
                    aj, ak = A[i, j], A[i, k]
                    A[i, j] = c * aj - s * ak
                    A[i, k] = s * aj + c * ak
        if not rotated:
            break
    smallest = np.inf
    for j in range(n):
        norm = 0.0
        for i in range(m):
            norm += A[i, j] * A[i, j]
        smallest = min(smallest, np.sqrt(norm))
    return smallest
