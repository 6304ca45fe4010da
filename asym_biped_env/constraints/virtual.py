"""Virtual constraints of one phase and of one step (paper Eq. 13, 18, 23, 24).

On the zero-dynamics manifold of phase v the outputs (Eq. 23)

    y = M13 (q_a - q_a*(theta) - h_c(theta) - h_s(theta, beta)) + M12 (q2 - q2*(theta))

vanish, that is ``q_a + N q2 = phi(theta)`` with ``N = M13^-1 M12`` and

    phi(theta) = q_a*(theta) + h_c(theta) + h_s(theta, beta) + N q2*(theta).

``q_a*`` is the phase's Bezier (Eq. 45-46), ``q2*`` the roll along the nominal orbit,
``h_s`` the cubic of Eq. 24 and ``h_c`` the correction of Eq. 18. ``h_c`` is rebuilt from
every post-impact state so that y = 0 and dy/dt = 0 just after impact (``h_s`` included),
and fades to zero with zero slope and curvature (a quintic) at ``hc_fraction`` of the way
from the post-impact theta to theta_f. Everything is batch-first: one step per robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import make_interp_spline

from asym_biped_env.constraints.bezier import bezier_in_theta
from asym_biped_env.constraints.outputs import OutputMatrices
from asym_biped_env.coordinates import N_Q, N_U, Stance, theta_of

__all__ = ["RollProfile", "PhaseSpec", "StepConstraint", "theta_of", "hs_profile", "bezier_power_table",
           "HS_ZERO_FRACTION", "OFF_ORBIT_RULES", "FADE_VALUE", "FADE_SLOPE"]

HS_ZERO_FRACTION = 0.9  # Eq. (24): h_s vanishes from 0.1 theta_ini + 0.9 theta_f on
OFF_ORBIT_RULES = ("hc", "bezier")
_Floats: TypeAlias = NDArray[np.float64]
Derivatives: TypeAlias = tuple[_Floats, _Floats, _Floats]  # a function of theta, d/dtheta, d^2/dtheta^2
_Maps: TypeAlias = tuple[_Floats, _Floats, _Floats, _Floats]


@dataclass(frozen=True)
class RollProfile:
    """q2*(theta): the nominal orbit's roll as a C4 quintic spline through orbit samples.

    Low-degree polynomial fits break periodicity (``docs/conventions.md``, "Heuristic
    controlled variables"); a spline through the integrator's samples is exact to the
    integrator's accuracy. It is quintic so that the zero dynamics stays smooth enough for a
    high-order adaptive integrator (a cubic's third-derivative jumps at every knot cost
    accuracy and step rejections). Outside the knots the spline's end pieces continue for
    ``SMOOTH_MARGIN`` (so that an integrator stage just past the pre-impact knot sees no
    kink), then the profile continues linearly with the slope there, so perturbed steps stay
    defined.
    """

    SMOOTH_MARGIN = 0.02  # rad of theta beyond each end knot

    theta: NDArray[np.float64]  # rad, increasing knots
    q2: NDArray[np.float64]  # rad, the orbit's roll at the knots

    def __post_init__(self) -> None:
        theta = np.asarray(self.theta, dtype=float)
        q2 = np.asarray(self.q2, dtype=float)
        if theta.ndim != 1 or theta.shape != q2.shape or theta.size < 6:
            raise ValueError(f"RollProfile needs >= 6 knots with matching shapes, found {theta.shape}, {q2.shape}")
        if not np.all(np.diff(theta) > 0):
            raise ValueError("RollProfile knots must be strictly increasing in theta")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "q2", q2)
        spline = make_interp_spline(theta, q2, k=5)
        # Not fields: derived from the knots (frozen, hence object.__setattr__); declared for type checkers.
        self._spline: Any
        self._ends: tuple[float, float, float, float, float, float]
        object.__setattr__(self, "_spline", spline)
        lo, hi = theta[0] - self.SMOOTH_MARGIN, theta[-1] + self.SMOOTH_MARGIN
        object.__setattr__(self, "_ends", (lo, hi, float(spline(lo)), float(spline(hi)),
                                           float(spline(lo, 1)), float(spline(hi, 1))))

    def __call__(self, theta: ArrayLike) -> Derivatives:
        """(q2*, dq2*/dtheta, d^2q2*/dtheta^2) at theta."""
        theta = np.asarray(theta, dtype=float)
        lo, hi, v_lo, v_hi, s_lo, s_hi = self._ends
        sp = self._spline
        inside = np.clip(theta, lo, hi)
        value, first, second = sp(inside), sp(inside, 1), sp(inside, 2)
        below, above = theta < lo, theta > hi
        value = np.where(below, v_lo + s_lo * (theta - lo), np.where(above, v_hi + s_hi * (theta - hi), value))
        first = np.where(below, s_lo, np.where(above, s_hi, first))
        second = np.where(below | above, 0.0, second)
        return value, first, second

    def to_dict(self) -> dict:
        return {"theta": self.theta.tolist(), "q2": self.q2.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> RollProfile:
        return cls(np.array(data["theta"]), np.array(data["q2"]))


@dataclass(frozen=True)
class PhaseSpec:
    """The nominal virtual constraints of one support phase of the gait."""

    stance: Stance
    alpha: NDArray[np.float64]  # (M + 1, 6) Bezier coefficients of q3..q8
    theta_ini: float | NDArray[np.float64]  # rad, theta at the start of the nominal step ((n,): a batch)
    theta_f: float | NDArray[np.float64]  # rad, theta at the nominal impact ((n,): a batch)
    outputs: OutputMatrices
    roll: RollProfile | None = None  # q2*(theta); needed when the outputs use q2

    def __post_init__(self) -> None:
        alpha = np.asarray(self.alpha, dtype=float)
        if alpha.ndim not in (2, 3) or alpha.shape[-1] != N_U or alpha.shape[-2] < 2:
            raise ValueError(f"alpha must have shape (M + 1, 6) with M >= 1, or (n, M + 1, 6) for a batch "
                             f"of gaits, found {alpha.shape}")
        if not np.all(np.asarray(self.theta_f) > np.asarray(self.theta_ini)):
            raise ValueError(f"theta_f must exceed theta_ini, found {self.theta_ini} .. {self.theta_f}")
        if self.outputs.uses_roll and self.roll is None:
            raise ValueError(f"outputs {self.outputs.names} depend on q2, so a roll profile q2*(theta) is needed")
        object.__setattr__(self, "alpha", alpha)

    @property
    def batched(self) -> bool:
        """True when alpha, theta_ini and theta_f hold one gait per robot (gait design)."""
        return self.alpha.ndim == 3

    def take(self, index: NDArray[np.intp] | NDArray[np.bool_]) -> PhaseSpec:
        if not self.batched:
            return self
        pick = lambda a: np.asarray(a)[index] if np.ndim(a) else a  # noqa: E731
        return replace(self, alpha=self.alpha[index], theta_ini=pick(self.theta_ini), theta_f=pick(self.theta_f))

    @property
    def degree(self) -> int:
        return self.alpha.shape[-2] - 1

    def power_table(self) -> NDArray:
        """:func:`bezier_power_table` of the nominal Bezier (built once for one gait)."""
        table = self.__dict__.get("_power_table")
        if table is None:
            table = bezier_power_table(self.alpha, np.asarray(self.theta_f, dtype=float) - self.theta_ini)
            if not self.batched:
                object.__setattr__(self, "_power_table", table)
        return table

    def nominal(self, theta: ArrayLike) -> Derivatives:
        """phi(theta) of the nominal orbit (no h_c, no h_s) and its two theta derivatives."""
        return self._target(theta, self.alpha, self.theta_ini, np.zeros(N_U))

    def _target(self, theta: ArrayLike, alpha: NDArray[np.float64], theta_ini: ArrayLike,
                beta: NDArray[np.float64]) -> Derivatives:
        """q_a*(theta) + h_s(theta, beta) + N q2*(theta), and its theta derivatives."""
        value, first, second = bezier_in_theta(alpha, theta, theta_ini, self.theta_f)
        hs, dhs, ddhs = hs_profile(theta, beta, self.theta_ini, self.theta_f)
        value, first, second = value + hs, first + dhs, second + ddhs
        if self.outputs.uses_roll:
            assert self.roll is not None  # __post_init__ requires it
            r, dr, ddr = self.roll(theta)
            n = self.outputs.N
            value = value + n * np.asarray(r)[..., None]
            first = first + n * np.asarray(dr)[..., None]
            second = second + n * np.asarray(ddr)[..., None]
        return value, first, second


def hs_profile(theta: ArrayLike, beta: ArrayLike, theta_ini: float | NDArray[np.float64],
               theta_f: float | NDArray[np.float64]) -> Derivatives:
    """Eq. (24): h_s(theta, beta), the cubic with h_s(theta_ini) = beta / 2,
    h_s(theta_mid) = beta, h_s = dh_s/dtheta = 0 at 0.1 theta_ini + 0.9 theta_f; zero after.

    With tau = (theta - theta_ini) / (theta_90 - theta_ini) the cubic is
    ``beta (1 - tau)^2 (1/2 + b tau)``, and the mid point tau = 5/9 fixes b = 657/80.
    """
    beta = np.asarray(beta, dtype=float)
    span = HS_ZERO_FRACTION * (np.asarray(theta_f) - theta_ini)
    tau = (np.asarray(theta, dtype=float) - theta_ini) / span
    active = (tau < 1.0)[..., None]
    tau = tau[..., None]
    span = span[..., None] if span.ndim else span
    b = 657.0 / 80.0
    one = 1.0 - tau
    value = one**2 * (0.5 + b * tau)
    first = -2.0 * one * (0.5 + b * tau) + one**2 * b
    second = 2.0 * (0.5 + b * tau) - 4.0 * one * b
    return (np.where(active, beta * value, 0.0), np.where(active, beta * first / span, 0.0),
            np.where(active, beta * second / span**2, 0.0))


FADE_VALUE = np.array([1.0, 0.0, 0.0, -10.0, 15.0, -6.0])  # f of _fade in powers of tau (h_c's value)
FADE_SLOPE = np.array([0.0, 1.0, 0.0, -6.0, 8.0, -3.0])  # g of _fade (h_c's slope)
_FADE_F, _FADE_G = FADE_VALUE, FADE_SLOPE
_FADE_EXPONENTS = np.arange(6)


def _bernstein_to_power(degree: int) -> NDArray:
    """T (M + 1, M + 1) with power coefficients = T @ Bezier coefficients (degree M)."""
    from math import comb
    T = np.zeros((degree + 1, degree + 1))
    for m in range(degree + 1):
        for k in range(m + 1):
            T[m, k] = comb(degree, k) * comb(degree - k, m - k) * (-1.0) ** (m - k)
    return T


def _derivative_table(coeffs: NDArray, span: ArrayLike) -> NDArray:
    """Power coefficients (..., K, 6) in u = (theta - theta0) / span -> (..., K, 18): the
    coefficients of the value, d/dtheta and d^2/dtheta^2, in the same powers of u."""
    K = coeffs.shape[-2]
    m = np.arange(K)[:, None]
    span = np.asarray(span, dtype=float)
    if span.ndim == 1:
        span = span[:, None, None]
    first = np.zeros_like(coeffs)
    second = np.zeros_like(coeffs)
    first[..., :K - 1, :] = (m[1:] * coeffs[..., 1:, :]) / span
    second[..., :K - 2, :] = (m[1:-1] * m[2:] * coeffs[..., 2:, :]) / span**2
    return np.concatenate([coeffs, first, second], axis=-1)


def bezier_power_table(alpha: NDArray, span: ArrayLike) -> NDArray:
    """The Bezier q_a* (Eq. 45-46) of coefficients alpha (..., M + 1, 6) in powers of
    s = (theta - theta_ini) / span: value | d/dtheta | d^2/dtheta^2, (..., M + 1, 18)."""
    degree = alpha.shape[-2] - 1
    power = np.einsum("mk,...kj->...mj", _bernstein_to_power(degree), alpha)
    return _derivative_table(power, span)


def _fade(tau: _Floats) -> tuple[_Floats, _Floats, _Floats, _Floats, _Floats, _Floats]:
    """Quintic Hermite basis on [0, 1]: (f, f', f'') with f(0)=1 and (g, g', g'') with g'(0)=1;
    both vanish with two derivatives at tau = 1 and have zero curvature at tau = 0."""
    t2, t3 = tau * tau, tau * tau * tau
    f = 1 - 10 * t3 + 15 * t2 * t2 - 6 * t2 * t3
    df = -30 * t2 + 60 * t3 - 30 * t2 * t2
    ddf = -60 * tau + 180 * t2 - 120 * t3
    g = tau - 6 * t3 + 8 * t2 * t2 - 3 * t2 * t3
    dg = 1 - 18 * t2 + 32 * t3 - 15 * t2 * t2
    ddg = -36 * tau + 96 * t2 - 60 * t3
    return f, df, ddf, g, dg, ddg


@dataclass(frozen=True)
class StepConstraint:
    """The constraints of one step for a batch of robots, fixed at its post-impact state."""

    phase: PhaseSpec
    beta: NDArray[np.float64]  # (n, 6) rad, event-based parameter of Eq. 23
    alpha: NDArray[np.float64]  # (M + 1, 6) or (n, M + 1, 6): the step's Bezier
    theta_ini: NDArray[np.float64]  # (n,) or scalar: the Bezier's s = 0
    theta_plus: NDArray[np.float64]  # (n,) theta just after impact
    hc_value: NDArray[np.float64]  # (n, 6) h_c(theta_plus)
    hc_slope: NDArray[np.float64]  # (n, 6) dh_c/dtheta at theta_plus
    hc_span: NDArray[np.float64]  # (n,) theta range over which h_c fades out
    rule: str = field(default="hc")

    @classmethod
    def from_post_impact(cls, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                         beta: NDArray | None = None, rule: str = "hc",
                         hc_fraction: float = 0.5) -> StepConstraint:
        """Constraints that put the post-impact state (n, 8) on the manifold (y = dy = 0).

        ``rule="hc"`` (the paper's Eq. 18): the polynomial correction h_c.
        ``rule="bezier"``: instead recompute alpha_0, alpha_1 and theta_ini from the state.
        A non-positive post-impact theta rate leaves the slope of h_c at zero (its value is
        still fitted); the step then reports a theta reversal.
        """
        if rule not in OFF_ORBIT_RULES:
            raise ValueError(f"rule must be one of {OFF_ORBIT_RULES}, found {rule!r}")
        if not 0.0 < hc_fraction <= 1.0:
            raise ValueError(f"hc_fraction must be in (0, 1], found {hc_fraction}")
        q_plus = np.atleast_2d(np.asarray(q_plus, dtype=float))
        dq_plus = np.atleast_2d(np.asarray(dq_plus, dtype=float))
        n = q_plus.shape[0]
        beta = np.zeros((n, N_U)) if beta is None else np.broadcast_to(np.asarray(beta, float), (n, N_U)).copy()
        N = phase.outputs.N
        theta_p = theta_of(q_plus)
        dtheta_p = theta_of(dq_plus)
        safe_rate = np.where(dtheta_p > 1e-9, dtheta_p, np.inf)
        lhs = q_plus[:, 2:] + N * q_plus[:, 1:2]  # q_a + N q2 at theta+
        dlhs = (dq_plus[:, 2:] + N * dq_plus[:, 1:2]) / safe_rate[:, None]  # d/dtheta
        zeros = np.zeros((n, N_U))
        if rule == "hc":
            target, dtarget, _ = phase._target(theta_p, phase.alpha, phase.theta_ini, beta)
            hc_value = lhs - target
            hc_slope = np.where(np.isfinite(safe_rate)[:, None], dlhs - dtarget, 0.0)
            span = hc_fraction * (phase.theta_f - theta_p)
            return cls(phase, beta, phase.alpha, np.asarray(phase.theta_ini), theta_p,
                       hc_value, hc_slope, span, rule)
        # rule == "bezier": alpha_0, alpha_1 and theta_ini from the state; no h_c.
        alpha = np.broadcast_to(phase.alpha, (n, *phase.alpha.shape[-2:])).copy()
        rest = phase._target(theta_p, np.zeros_like(alpha), theta_p, beta)  # h_s + N q2* only
        alpha[:, 0] = lhs - rest[0]
        slope = np.where(np.isfinite(safe_rate)[:, None], dlhs - rest[1], 0.0)
        alpha[:, 1] = alpha[:, 0] + slope * (phase.theta_f - theta_p)[:, None] / phase.degree
        return cls(phase, beta, alpha, theta_p, theta_p, zeros, zeros, np.ones(n), rule)

    def take(self, index: NDArray[np.intp] | NDArray[np.bool_]) -> StepConstraint:
        """The constraints of a subset of the robots."""
        def pick(a: ArrayLike, per_robot_ndim: int) -> NDArray:
            a = np.asarray(a)
            return a[index] if a.ndim == per_robot_ndim else a
        return StepConstraint(self.phase.take(index), self.beta[index], pick(self.alpha, 3), pick(self.theta_ini, 1),
                              self.theta_plus[index], self.hc_value[index], self.hc_slope[index],
                              self.hc_span[index], self.rule)

    def phi(self, theta: NDArray) -> Derivatives:
        """phi(theta) = q_a*(theta) + h_c + h_s + N q2*, and d/dtheta, d^2/dtheta^2: (n, 6) each.

        The Bezier and h_c parts are evaluated from power-basis tables built once per step
        (``_tables``): a few numpy calls instead of a Bernstein basis per call.
        """
        theta = np.asarray(theta, dtype=float)
        tab = self._tables()
        s = (theta - tab["theta0"]) * tab["inv_span"]
        powers = s[:, None] ** tab["exponents"]
        out = powers @ tab["bezier"] if tab["bezier"].ndim == 2 else np.einsum("nk,nkj->nj", powers, tab["bezier"])
        tau = (theta - self.theta_plus) / self.hc_span
        if not tau.min() >= 1.0:  # h_c is still fading in for some robot (NaN also lands here)
            inside = ((tau >= 0.0) & (tau < 1.0))[:, None]
            tau_c = np.minimum(np.maximum(tau, 0.0), 1.0)[:, None] ** _FADE_EXPONENTS
            out = out + np.where(inside, np.einsum("nk,nkj->nj", tau_c, tab["hc"]), 0.0)
        value, first, second = out[:, :N_U], out[:, N_U:2 * N_U], out[:, 2 * N_U:]
        if tab["with_hs"]:
            hs, dhs, ddhs = hs_profile(theta, self.beta, self.phase.theta_ini, self.phase.theta_f)
            value, first, second = value + hs, first + dhs, second + ddhs
        if tab["uses_roll"]:
            assert self.phase.roll is not None  # PhaseSpec requires it
            r, dr, ddr = self.phase.roll(theta)
            n = self.phase.outputs.N
            value = value + n * np.asarray(r)[..., None]
            first = first + n * np.asarray(dr)[..., None]
            second = second + n * np.asarray(ddr)[..., None]
        return value, first, second

    def _tables(self) -> dict:
        """Power-basis coefficients (value | d/dtheta | d^2/dtheta^2, 18 columns) of the Bezier
        in s and of h_c in its fade variable, built on first use."""
        tab = self.__dict__.get("_fast")
        if tab is not None:
            return tab
        alpha = np.asarray(self.alpha, dtype=float)
        degree = alpha.shape[-2] - 1
        theta0 = np.asarray(self.theta_ini, dtype=float)
        span = np.asarray(self.phase.theta_f, dtype=float) - theta0
        bez = bezier_power_table(alpha, span)
        n = self.theta_plus.shape[0]
        span_c = self.hc_span
        v0, s0 = self.hc_value, self.hc_slope * span_c[:, None]
        coeffs = v0[:, None, :] * _FADE_F[None, :, None] + s0[:, None, :] * _FADE_G[None, :, None]  # (n, 6, 6)
        hc = _derivative_table(coeffs, span_c[:, None, None] * np.ones((n, 1, 1)))
        tab = {"theta0": theta0, "inv_span": 1.0 / span, "exponents": np.arange(degree + 1), "bezier": bez,
               "hc": hc, "with_hs": bool(np.any(self.beta != 0.0)), "uses_roll": self.phase.outputs.uses_roll}
        one = None
        if n == 1 and bez.ndim == 2 and theta0.ndim == 0 and np.ndim(span) == 0 \
                and not tab["with_hs"] and not tab["uses_roll"]:
            one = (float(theta0), float(1.0 / span), bez, tab["exponents"], float(self.theta_plus[0]),
                   float(span_c[0]), hc[0])
        tab["one"] = one
        Z = np.zeros((4, N_Q))
        Z[1, 0] = Z[2, 1] = 1.0
        tab["Z"] = Z
        object.__setattr__(self, "_fast", tab)
        return tab

    def manifold_state(self, xi: NDArray) -> _Maps:
        """Zero-dynamics state xi = (theta, q2, dtheta, dq2), (n, 4) -> q, dq, Lambda, kappa.

        ``q = Psi [theta, q2, phi(theta) - N q2]``; ``dq = Lambda [dtheta, dq2]``;
        ``ddq = Lambda [ddtheta, ddq2] + kappa`` with ``kappa`` the dtheta^2 term.
        """
        theta, q2, dtheta, dq2 = xi[:, 0], xi[:, 1], xi[:, 2], xi[:, 3]
        N = self.phase.outputs.N
        phi, dphi, ddphi = self.phi(theta)
        n = xi.shape[0]
        q = np.empty((n, N_Q))
        q[:, 2:] = phi - N * q2[:, None]
        q[:, 1] = q2
        q[:, 0] = -theta - 0.5 * q[:, 2]
        lam = np.zeros((n, N_Q, 2))
        lam[:, 2:, 0] = dphi
        lam[:, 2:, 1] = -N
        lam[:, 1, 1] = 1.0
        lam[:, 0, 0] = -1.0 - 0.5 * dphi[:, 0]
        lam[:, 0, 1] = 0.5 * N[0]
        dq = lam[:, :, 0] * dtheta[:, None] + lam[:, :, 1] * dq2[:, None]
        kappa = np.zeros((n, N_Q))
        kappa[:, 2:] = ddphi * (dtheta**2)[:, None]
        kappa[:, 0] = -0.5 * kappa[:, 2]
        return q, dq, lam, kappa

    def manifold_terms(self, xi: NDArray) -> _Maps:
        """The zero dynamics' view of :meth:`manifold_state`, in fewer array operations:
        ``q`` (n, 8), ``dq`` (n, 8), ``Y`` (n, 8, 3) = [Lambda | kappa] and ``dphi`` (n, 6).

        Eq. (11): ``q = G^T [theta, q2, phi]`` with ``G`` constant (q1 = -theta - q3 / 2,
        q_a = phi - N q2); the Lambda columns and kappa follow by the same map.
        """
        n = xi.shape[0]
        theta, dtheta, dq2 = xi[:, 0], xi[:, 2], xi[:, 3]
        G, lam1 = self._manifold_maps()
        value, first, second = self.phi(theta)
        Z = np.empty((n, 3, N_Q))
        Z[:, 0, 0] = theta
        Z[:, 0, 1] = xi[:, 1]
        Z[:, 1:, :2] = 0.0
        Z[:, 1, 0] = 1.0
        Z[:, 0, 2:] = value
        Z[:, 1, 2:] = first
        np.multiply(second, (dtheta * dtheta)[:, None], out=Z[:, 2, 2:])
        W = Z @ G  # rows: q, Lambda[:, :, 0], kappa
        q = W[:, 0]
        dq = W[:, 1] * dtheta[:, None] + lam1 * dq2[:, None]
        Y = np.empty((n, N_Q, 3))
        Y[:, :, 0] = W[:, 1]
        Y[:, :, 1] = lam1
        Y[:, :, 2] = W[:, 2]
        return q, dq, Y, first

    def phi_one(self, theta: float) -> NDArray[np.float64] | None:
        """phi, phi', phi'' of one robot (a plain Bezier, no h_s, no roll) as one (18,) array,
        or None when this case does not apply (use :meth:`phi`)."""
        one = self._tables()["one"]
        if one is None:
            return None
        theta0, inv_span, bez, exps, theta_plus, span_c, hc = one
        out = ((theta - theta0) * inv_span) ** exps @ bez
        tau = (theta - theta_plus) / span_c
        if 0.0 <= tau < 1.0:
            out = out + tau ** _FADE_EXPONENTS @ hc
        return out

    def manifold_one(self, xi: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
        """:meth:`manifold_terms` for one robot (n = 1, a plain Bezier): ``q`` (8,), ``dq``
        (8,), ``Lambda | kappa`` transposed (3, 8). None when this case does not apply."""
        tab = self._tables()
        if tab["one"] is None:
            return None
        theta, q2, dtheta, dq2 = xi.tolist()
        out = self.phi_one(theta)
        assert out is not None  # the case applies (tab["one"] is set)
        G, _ = self._manifold_maps()
        Z = tab["Z"].copy()  # rows [theta, q2, phi], [1, 0, phi'], [0, 1, 0], [0, 0, phi'' dtheta^2]
        Z[0, 0] = theta
        Z[0, 1] = q2
        Z[0, 2:] = out[:N_U]
        Z[1, 2:] = out[N_U:2 * N_U]
        Z[3, 2:] = out[2 * N_U:] * (dtheta * dtheta)
        W = Z @ G  # rows: q, Lambda[:, 0], Lambda[:, 1], kappa
        return W[0], W[1] * dtheta + W[2] * dq2, W[1:]

    def _manifold_maps(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        maps = self.__dict__.get("_maps")
        if maps is None:
            N = self.phase.outputs.N
            G = np.zeros((N_Q, N_Q))  # [theta, q2, phi] -> q (applied on the right)
            G[0, 0] = -1.0
            G[1, 1] = 1.0
            G[1, 2:] = -N
            G[1, 0] = 0.5 * N[0]
            G[2:, 2:] = np.eye(N_U)
            G[2, 0] = -0.5
            lam1 = np.concatenate([[0.5 * N[0], 1.0], -N])  # d q / d q2 on the manifold
            maps = (G, lam1)
            object.__setattr__(self, "_maps", maps)
        return maps

    def outputs(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> _Maps:
        """Four arrays: y/M13 = q_a + N q2 - phi(theta) (n, 6), its rate (n, 6), its Jacobian
        d(y/M13)/dq (n, 6, 8), and phi''(theta) dtheta^2 (n, 6), so that
        d^2(y/M13)/dt^2 = (d(y/M13)/dq) ddq - phi'' dtheta^2."""
        N = self.phase.outputs.N
        theta, dtheta = theta_of(q), theta_of(dq)
        phi, dphi, ddphi = self.phi(theta)
        y = q[:, 2:] + N * q[:, 1:2] - phi
        dy = dq[:, 2:] + N * dq[:, 1:2] - dphi * dtheta[:, None]
        jac = np.zeros((q.shape[0], N_U, N_Q))
        jac[:, :, 2:] = np.eye(N_U)
        jac[:, :, 1] = N
        jac[:, :, 0] += dphi  # d theta / d q1 = -1
        jac[:, :, 2] += 0.5 * dphi  # d theta / d q3 = -1/2
        return y, dy, jac, ddphi * (dtheta**2)[:, None]
