"""Which robot walks: the parameter error that explains the joint rates just after an impact.

At each impact the env reports the section state ``z`` of the step that ended and, with
``observe_impact``, the joint rates just after the impact (dq+). The gait's model predicts dq+
from z alone: the pre-impact state on the gait's constraint surface where the swing foot meets
the ground (:func:`~asym_biped_env.hybrid.section.pre_impact_state`; where that happens depends
on the lengths), then the impact map and relabeling (Eq. 5-6). A robot whose lengths or masses
differ shows other rates from the same z: half a percent on one leg segment moves them by about
2 rad/s.

:func:`identify_from_impact` finds the relative parameter error ``dp`` (per field of
:data:`FIELDS`, ``p = p_gait (1 + dp)``) that explains the observed rates: the maximum a
posteriori estimate under a Gaussian prior (:data:`PRIOR_SPREAD`) and rate noise
(:data:`RATE_NOISE`), by Gauss-Newton with the Jacobian at each iterate, each step halved until
it lowers the objective. The rates are strongly nonlinear in dp and depend on z (between starts
of the paper's box their change for one leg segment differs by 5-10 %): with one step
linearised at the gait's robot, or a Jacobian taken at the gait's z* instead of the observed z,
the reference walks far fewer half-percent leg errors.

Two directions of dp no impact shows: every length scaled alike, and every mass scaled alike
(the touchdown and the impact map are homogeneous in both), so the prior alone sets them. The
masses' common scale does not change the motion; the lengths' does, through gravity's time scale,
which only the steps themselves show.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.hybrid.section import post_impact_state
from asym_biped_env.model.biped import N_Q, BipedModel, Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import SENSITIVITY_FIELDS

__all__ = ["FIELDS", "PRIOR_SPREAD", "RATE_NOISE", "scaled_params", "relative_error", "impact_rates",
           "identify_from_impact", "identify_from_impacts", "Impact"]

FIELDS = SENSITIVITY_FIELDS  # L1 L2 L3 L4 L5 W m1 m2 m3 m4 m5
# The prior spread of each relative error: the lengths and the hip width 1 %, the masses 5 %.
PRIOR_SPREAD = np.array([0.01] * 6 + [0.05] * 5)
RATE_NOISE = 1e-3  # rad/s: what of the observed rates no parameter error explains
_MAX_PRIOR_SPREADS = 3.0  # each Gauss-Newton iterate stays within 3 prior spreads
_JACOBIAN_STEP = 1e-4  # relative step of the forward differences


def scaled_params(params: BipedParams, relative_error: ArrayLike) -> BipedParams:
    """``params`` with each field of :data:`FIELDS` times ``1 + relative_error[i]``."""
    error = np.asarray(relative_error, dtype=float)
    if error.shape != (len(FIELDS),):
        raise ValueError(f"relative_error must have shape ({len(FIELDS)},) for {FIELDS}, found {error.shape}")
    return dataclasses.replace(params, **{f: getattr(params, f) * (1.0 + float(e)) for f, e in zip(FIELDS, error)})


def relative_error(params: BipedParams, nominal: BipedParams, fields: Sequence[str] = FIELDS) -> NDArray:
    """The inverse of :func:`scaled_params`: each of ``fields`` of ``params`` over ``nominal``'s, minus 1."""
    return np.array([getattr(params, f) / getattr(nominal, f) - 1.0 for f in fields])


def impact_rates(gait: Gait, stance: Stance | int, z: ArrayLike, relative_error: ArrayLike | None = None) -> NDArray:
    """(n, 8): the joint rates just after the impact that ends phase ``stance`` at section
    states z (n, 3), as the robot ``scaled_params(gait.params, relative_error)`` (default: the
    gait's own) walking the gait's constraints would show them."""
    stance = Stance(stance)
    z = np.atleast_2d(np.asarray(z, dtype=float))
    params = gait.params if relative_error is None else scaled_params(gait.params, relative_error)
    model = gait.model if relative_error is None else BipedModel(params)
    return post_impact_state(model, gait.phase(stance), z).dq_plus


def identify_from_impact(gait: Gait, stance: Stance | int, z: ArrayLike, rates: ArrayLike,
                         valid: ArrayLike | None = None, prior: ArrayLike = PRIOR_SPREAD, noise: float = RATE_NOISE,
                         iterations: int = 3) -> NDArray:
    """(11,): the relative parameter error (see the module docstring) that explains ``rates``
    (8,), the joint rates observed just after the impact that ends phase ``stance`` at section
    state ``z`` (3,). ``valid`` (8,) masks rates the observation clipped. Returns the last
    accepted iterate (:func:`identify_from_impacts`)."""
    return identify_from_impacts(gait, [Impact(Stance(stance), z, rates, valid)], prior, noise, iterations)


@dataclasses.dataclass(frozen=True)
class Impact:
    """One observed impact: it ends phase ``stance`` at section state ``z`` (3,), and the joint
    rates just after it are ``rates`` (8,); ``valid`` (8,) masks those the observation clipped."""

    stance: Stance
    z: ArrayLike
    rates: ArrayLike
    valid: ArrayLike | None = None


def identify_from_impacts(gait: Gait, impacts: Sequence[Impact], prior: ArrayLike = PRIOR_SPREAD,
                          noise: float = RATE_NOISE, iterations: int = 8, start: ArrayLike | None = None) -> NDArray:
    """(11,): the relative parameter error that explains the rates of every impact of
    ``impacts`` at once (the MAP estimate of the module docstring, their residuals stacked),
    from ``start`` (default 0; say the estimate from fewer of these impacts). Each Gauss-Newton
    step is halved until it lowers the MAP objective: where the observation clipped some rates,
    full steps from dp = 0 overshoot to the prior's bounds. Returns the last accepted iterate
    (``start`` if none is)."""
    if not impacts:
        raise ValueError("identify_from_impacts needs at least one impact")
    fit = _MapFit(gait, impacts, np.asarray(prior, dtype=float), noise)
    dp = np.zeros(len(FIELDS)) if start is None else np.array(start, dtype=float).reshape(len(FIELDS))
    try:
        base = fit.predicted(dp)
    except ValueError:  # the start is off the physical parameters
        return dp
    value = fit.objective(dp, base)
    for _ in range(iterations):
        try:
            step = fit.gauss_newton_step(dp, base)
        except ValueError:  # a difference left the physical parameters
            break
        accepted = fit.halved_until_lower(dp, step, value)
        if accepted is None:
            break
        dp, base, value = accepted
    return dp


class _MapFit:
    """The MAP objective of :func:`identify_from_impacts`:
    |rates - predicted(dp)|^2 / noise^2 (the rates not clipped) + |dp|^2 / prior^2."""

    def __init__(self, gait: Gait, impacts: Sequence[Impact], prior: NDArray, noise: float) -> None:
        self.gait, self.impacts, self.noise = gait, impacts, noise
        self.bound = _MAX_PRIOR_SPREADS * prior
        self.weight = 1.0 / prior**2
        self.z = [np.asarray(i.z, dtype=float).reshape(1, 3) for i in impacts]
        self.rates = np.concatenate([np.asarray(i.rates, dtype=float).reshape(N_Q) for i in impacts])
        self.use = np.concatenate([np.ones(N_Q, bool) if i.valid is None else np.asarray(i.valid, bool).reshape(N_Q)
                                   for i in impacts])

    def predicted(self, dp: NDArray) -> NDArray:
        """The rates of every impact that the robot dp shows (raises ValueError off the physical
        parameters)."""
        return np.concatenate([impact_rates(self.gait, i.stance, zi, dp)[0] for i, zi in zip(self.impacts, self.z)])

    def objective(self, dp: NDArray, predicted: NDArray) -> float:
        residual = (self.rates - predicted)[self.use]
        return float(residual @ residual / self.noise**2 + dp @ (self.weight * dp))

    def gauss_newton_step(self, dp: NDArray, base: NDArray) -> NDArray:
        """min |residual - J d|^2 / noise^2 + |dp + d|^2_weight, J by forward differences at dp."""
        J = np.stack([(self.predicted(dp + _JACOBIAN_STEP * e) - base) / _JACOBIAN_STEP for e in np.eye(len(FIELDS))],
                     axis=1)[self.use]
        residual = (self.rates - base)[self.use]
        normal = J.T @ J / self.noise**2 + np.diag(self.weight)
        return np.linalg.solve(normal, J.T @ residual / self.noise**2 - self.weight * dp)

    def halved_until_lower(self, dp: NDArray, step: NDArray, value: float,
                           halvings: int = 12) -> tuple[NDArray, NDArray, float] | None:
        """The first of dp + step, dp + step / 2, ... (within 3 prior spreads) that lowers the
        objective, with its predicted rates and objective; None if none of them does."""
        for _ in range(halvings):
            candidate = np.clip(dp + step, -self.bound, self.bound)
            try:
                predicted = self.predicted(candidate)
            except ValueError:  # off the physical parameters
                predicted = None
            if predicted is not None and np.all(np.isfinite(predicted)):
                candidate_value = self.objective(candidate, predicted)
                if candidate_value < value:
                    return candidate, predicted, candidate_value
            step = step / 2.0
        return None
