"""The compiled small-matrix linear algebra against numpy's LAPACK."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from asym_biped_env._linalg import singular_values_exceed, smallest_singular_value

# Entries of the size a decoupling matrix has (0, or 1e-6 to 10 in magnitude): A^T A must not underflow.
ENTRY = st.one_of(st.just(0.0), st.floats(1e-6, 10.0), st.floats(-10.0, -1e-6))
SQUARE = arrays(np.float64, (6, 6), elements=ENTRY)


@settings(max_examples=200, deadline=None)
@given(SQUARE)
def test_smallest_singular_value_matches_lapack(A):
    expected = np.linalg.svd(A, compute_uv=False)[-1]
    # One-sided Jacobi: absolute error about 1e-15 sigma_max (measured: 6e-16 on O(1) matrices).
    assert abs(smallest_singular_value(A.copy()) - expected) <= 1e-13 * max(1.0, np.linalg.norm(A, 2))


@settings(max_examples=200, deadline=None)
@given(SQUARE, st.floats(0.5, 2.0))
def test_the_exact_test_decides_as_the_singular_value(A, ratio):
    sigma = np.linalg.svd(A, compute_uv=False)[-1]
    bound = ratio * sigma
    # The test's rounding is about 1e-16 ||A||^2 / bound; away from that band it must agree.
    band = 1e-12 * np.linalg.norm(A, 2) ** 2 / max(bound, 1e-300)
    if abs(sigma - bound) > band:
        assert singular_values_exceed(A, bound, np.empty((6, 6))) == (sigma > bound)


def test_the_exact_test_refuses_non_finite_and_rank_deficient_matrices():
    A = np.eye(6)
    assert singular_values_exceed(A, 0.999, np.empty((6, 6)))
    assert not singular_values_exceed(A, 1.001, np.empty((6, 6)))
    A[3] = A[2]
    assert not singular_values_exceed(A, 1e-9, np.empty((6, 6)))
    B = np.eye(6)
    B[0, 0] = np.nan
    assert not singular_values_exceed(B, 0.1, np.empty((6, 6)))
