"""Bezier polynomials of the virtual constraints (paper Eq. 45-46).

Convention, stated once: a Bezier polynomial of **degree M has M + 1 coefficients**
``alpha[0..M]`` and ``b(s) = sum_k alpha_k C(M, k) s^k (1 - s)^(M - k)`` on ``s in [0, 1]``;
outside [0, 1] the same polynomial is extrapolated. ``alpha`` has shape (M + 1, n) for n
joints. In a phase, ``s = (theta - theta_ini) / (theta_f - theta_ini)`` with
``theta = -q1 - q3 / 2``.
"""

from __future__ import annotations

from math import comb

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["bezier", "bezier_derivative_coefficients", "bezier_in_theta"]


def _basis(s: ArrayLike, degree: int) -> NDArray:
    """(..., degree + 1) Bernstein basis at s."""
    k = np.arange(degree + 1)
    binom = np.array([comb(degree, int(i)) for i in k], dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    return binom * s**k * (1.0 - s) ** (degree - k)


def bezier_derivative_coefficients(alpha: NDArray) -> NDArray:
    """Coefficients of d b / d s, a Bezier of degree M - 1: ``M (alpha_{k+1} - alpha_k)``."""
    degree = alpha.shape[-2] - 1
    if degree == 0:
        return np.zeros_like(alpha)
    return degree * np.diff(alpha, axis=-2)


def bezier(alpha: ArrayLike, s: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """Value, d/ds and d^2/ds^2 at s, each (..., n).

    ``alpha`` is (M + 1, n), or (..., M + 1, n) with one set of coefficients per robot.
    """
    alpha = np.asarray(alpha, dtype=float)
    if alpha.ndim < 2 or alpha.shape[-2] < 2:
        raise ValueError(f"alpha must have shape (M + 1, n) with degree M >= 1, found {alpha.shape}")
    d1 = bezier_derivative_coefficients(alpha)
    d2 = bezier_derivative_coefficients(d1)
    degree = alpha.shape[-2] - 1

    def combine(basis: NDArray, coeffs: NDArray) -> NDArray:
        if coeffs.ndim == 2:
            return basis @ coeffs
        return np.einsum("...k,...kj->...j", basis, coeffs)

    value = combine(_basis(s, degree), alpha)
    first = combine(_basis(s, degree - 1), d1)
    second = combine(_basis(s, degree - 2), d2) if degree >= 2 else np.zeros_like(value)
    return value, first, second


def bezier_in_theta(alpha: ArrayLike, theta: ArrayLike, theta_ini: ArrayLike,
                    theta_f: float | NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Value and first and second derivatives in theta (chain rule through s).

    ``theta_ini`` may be an array of the batch shape (one start per robot).
    """
    span = np.asarray(theta_f - np.asarray(theta_ini, dtype=float))
    s = (np.asarray(theta, dtype=float) - theta_ini) / span
    value, first, second = bezier(alpha, s)
    span = span[..., None] if span.ndim else span
    return value, first / span, second / span**2
