"""Tests of the Bezier polynomials of the virtual constraints (paper Eq. 45-46).

Oracles independent of the implementation:

* values by de Casteljau's algorithm (repeated linear interpolation of the control points),
  not the Bernstein basis the implementation sums;
* endpoint values and slopes from the defining properties of a Bezier curve;
* derivatives by central finite differences, which must converge under step halving.

Convention (style.md): a Bezier polynomial of degree M has M + 1 coefficients.
"""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest

from asym_biped_env.constraints.bezier import bezier, bezier_derivative_coefficients, bezier_in_theta

DEGREES = [1, 2, 3, 5, 8]
N_JOINTS = 6


def de_casteljau(alpha: np.ndarray, s: float) -> np.ndarray:
    """Value of the Bezier curve with control points alpha (M + 1, n) at s."""
    points = np.array(alpha, dtype=float)
    while points.shape[0] > 1:
        points = (1.0 - s) * points[:-1] + s * points[1:]
    return points[0]


def random_alpha(rng, degree, n=N_JOINTS):
    return rng.normal(scale=0.5, size=(degree + 1, n))


@pytest.mark.parametrize("degree", DEGREES, ids=[f"M{m}" for m in DEGREES])
def test_degree_m_has_m_plus_one_coefficients(rng, degree):
    alpha = random_alpha(rng, degree)
    # M + 1 rows are a degree-M polynomial: its (M+1)-th derivative in s vanishes, its M-th
    # does not. Differencing the coefficients M times leaves one row, M + 1 times none.
    d = alpha
    for _ in range(degree):
        d = bezier_derivative_coefficients(d)
    assert d.shape == (1, N_JOINTS)
    # The M-th derivative of a degree-M Bezier is M! times the M-th forward difference.
    np.testing.assert_allclose(d, factorial(degree) * np.diff(alpha, n=degree, axis=0), rtol=1e-12, atol=1e-12)
    # and the curve matches de Casteljau on M + 1 control points.
    for s in (0.0, 0.3, 0.77, 1.0):
        value, _, _ = bezier(alpha, s)
        np.testing.assert_allclose(value, de_casteljau(alpha, s), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("degree", DEGREES, ids=[f"M{m}" for m in DEGREES])
def test_values_match_de_casteljau(rng, degree):
    alpha = random_alpha(rng, degree)
    s = np.array([-0.2, 0.0, 0.1, 0.5, 0.9, 1.0, 1.3])  # also extrapolation outside [0, 1]
    value, _, _ = bezier(alpha, s)
    assert value.shape == (s.size, N_JOINTS)
    expected = np.array([de_casteljau(alpha, si) for si in s])
    np.testing.assert_allclose(value, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("degree", DEGREES, ids=[f"M{m}" for m in DEGREES])
def test_endpoint_values_and_slopes(rng, degree):
    alpha = random_alpha(rng, degree)
    v0, d0, _ = bezier(alpha, 0.0)
    v1, d1, _ = bezier(alpha, 1.0)
    np.testing.assert_allclose(v0, alpha[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(v1, alpha[-1], rtol=0, atol=1e-14)
    np.testing.assert_allclose(d0, degree * (alpha[1] - alpha[0]), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(d1, degree * (alpha[-1] - alpha[-2]), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("degree", [2, 3, 5], ids=["M2", "M3", "M5"])
def test_endpoint_curvature(rng, degree):
    alpha = random_alpha(rng, degree)
    _, _, dd0 = bezier(alpha, 0.0)
    _, _, dd1 = bezier(alpha, 1.0)
    m = degree
    np.testing.assert_allclose(dd0, m * (m - 1) * (alpha[2] - 2 * alpha[1] + alpha[0]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dd1, m * (m - 1) * (alpha[-1] - 2 * alpha[-2] + alpha[-3]), rtol=1e-12, atol=1e-12)


def _central(fun, x, h):
    f_p, f_m, f_0 = fun(x + h), fun(x - h), fun(x)
    return (f_p - f_m) / (2 * h), (f_p - 2 * f_0 + f_m) / h**2


@pytest.mark.parametrize("degree", [3, 5], ids=["M3", "M5"])
def test_derivatives_match_finite_differences(rng, degree):
    alpha = random_alpha(rng, degree)
    s = np.array([0.0, 0.13, 0.5, 0.81, 1.0])
    _, first, second = bezier(alpha, s)

    def value(x):
        return np.array([de_casteljau(alpha, xi) for xi in x])

    errors = []
    for h in (1e-2, 5e-3, 2.5e-3):
        fd1, fd2 = _central(value, s, h)
        errors.append((np.max(np.abs(fd1 - first)), np.max(np.abs(fd2 - second))))
    e1, e2 = np.array(errors).T
    scale = 1.0 + np.max(np.abs(first)) + np.max(np.abs(second))
    assert e1[-1] < 1e-4 * scale and e2[-1] < 1e-3 * scale, errors
    # Central differences are second order: halving the step divides the error by about 4.
    # (Skipped when already at rounding level, e.g. the second difference of a cubic is exact.)
    for e in (e1, e2):
        if e[0] > 1e-8:
            assert e[1] < 0.35 * e[0] and e[2] < 0.35 * e[1], errors


@pytest.mark.parametrize("degree", [3, 5], ids=["M3", "M5"])
def test_bezier_in_theta_chain_rule(rng, degree):
    alpha = random_alpha(rng, degree)
    theta_ini, theta_f = -0.208133, 0.153005
    theta = np.array([-0.25, -0.208133, -0.1, 0.0, 0.1, 0.153005, 0.2])
    value, first, second = bezier_in_theta(alpha, theta, theta_ini, theta_f)
    s = (theta - theta_ini) / (theta_f - theta_ini)
    np.testing.assert_allclose(value, np.array([de_casteljau(alpha, si) for si in s]), rtol=1e-12, atol=1e-12)

    def value_of(th):
        return np.array([de_casteljau(alpha, (t - theta_ini) / (theta_f - theta_ini)) for t in th])

    h = 1e-4
    fd1, fd2 = _central(value_of, theta, h)
    np.testing.assert_allclose(first, fd1, rtol=1e-6, atol=1e-6 * np.max(np.abs(first)))
    np.testing.assert_allclose(second, fd2, rtol=1e-4, atol=1e-4 * np.max(np.abs(second)))


def test_bezier_in_theta_per_robot_theta_ini(rng):
    """theta_ini of the batch shape: one start per robot (the 'bezier' off-orbit rule)."""
    alpha = random_alpha(rng, 5)
    theta_f = 0.15
    theta_ini = np.array([-0.2, -0.1, 0.0])
    theta = np.array([-0.15, 0.05, 0.1])
    value, first, second = bezier_in_theta(alpha, theta, theta_ini, theta_f)
    for i in range(3):
        v, d1, d2 = bezier_in_theta(alpha, theta[i], float(theta_ini[i]), theta_f)
        np.testing.assert_allclose(value[i], v, rtol=0, atol=1e-14)
        np.testing.assert_allclose(first[i], d1, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(second[i], d2, rtol=1e-14, atol=1e-13)


@pytest.mark.parametrize("degree", [3, 5], ids=["M3", "M5"])
def test_batched_per_robot_alpha_equals_looping(rng, degree):
    n = 4
    alpha = rng.normal(size=(n, degree + 1, N_JOINTS))
    s = rng.uniform(-0.1, 1.1, size=n)
    value, first, second = bezier(alpha, s)
    assert value.shape == first.shape == second.shape == (n, N_JOINTS)
    for i in range(n):
        v, d1, d2 = bezier(alpha[i], s[i])
        np.testing.assert_allclose(value[i], v, rtol=0, atol=1e-14)
        np.testing.assert_allclose(first[i], d1, rtol=1e-14, atol=1e-13)
        np.testing.assert_allclose(second[i], d2, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(value[i], de_casteljau(alpha[i], s[i]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("alpha_shape", [(6,), (1, 6), ()], ids=["1d", "degree0", "scalar"])
def test_bad_shape_raises(alpha_shape):
    alpha = np.ones(alpha_shape)
    with pytest.raises(ValueError, match="M \\+ 1"):
        bezier(alpha, 0.5)
