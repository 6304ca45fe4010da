"""A period-2 gait: the virtual constraints of both support phases and their fixed points."""

from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.outputs import output_matrices, resolve_selection
from asym_biped_env.constraints.virtual import PhaseSpec, RollProfile
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams

__all__ = ["Gait", "gait_from_reference_orbit", "orbit_roll_profiles"]


@dataclass(frozen=True)
class Gait:
    """Both phases' constraints (v = 1 left, v = 2 right) and the nominal pre-impact states."""

    params: BipedParams
    phases: dict  # Stance -> PhaseSpec
    q_minus: dict  # Stance -> (8,) nominal pre-impact configuration at the end of that phase
    dq_minus: dict  # Stance -> (8,) nominal pre-impact velocities
    selection: tuple  # (left names, right names)
    source: str = ""
    design: dict = field(default_factory=dict, compare=False)  # the design record of a gait file

    @property
    def model(self) -> BipedModel:
        return BipedModel(self.params)

    def phase(self, stance) -> PhaseSpec:
        return self.phases[Stance(stance)]

    def z_star(self, stance) -> NDArray:
        """Nominal section coordinate (q2, dtheta, dq2) at the end of phase ``stance``."""
        q, dq = self.q_minus[Stance(stance)], self.dq_minus[Stance(stance)]
        return np.array([q[1], -dq[0] - 0.5 * dq[2], dq[1]])

    def with_outputs(self, selection, rolls: dict | None = None) -> Gait:
        """The same orbit with another output selection (named, or (left, right) name lists).

        ``rolls`` maps Stance -> RollProfile; needed when the selection uses q2.
        """
        left, right = resolve_selection(selection)
        model = self.model
        phases = {}
        for stance, names in ((Stance.LEFT, left), (Stance.RIGHT, right)):
            ph = self.phases[stance]
            outputs = output_matrices(model, names, stance, self.q_minus[stance])
            roll = (rolls or {}).get(stance, ph.roll)
            phases[stance] = replace(ph, outputs=outputs, roll=roll if outputs.uses_roll else ph.roll)
        return replace(self, phases=phases, selection=(left, right))


def gait_from_reference_orbit(path: str | pathlib.Path, params: BipedParams | None = None,
                              selection="actuated") -> Gait:
    """Load a gait in the layout of ``reference_orbit.json`` (actuated outputs, no q2* fits)."""
    data = json.loads(pathlib.Path(path).read_text())
    params = params or BipedParams()
    model = BipedModel(params)
    left, right = resolve_selection(selection)
    q_minus = {Stance.LEFT: np.array(data["x1_minus"]["q"]), Stance.RIGHT: np.array(data["x2_minus"]["q"])}
    dq_minus = {Stance.LEFT: np.array(data["x1_minus"]["dq"]), Stance.RIGHT: np.array(data["x2_minus"]["dq"])}
    phases = {}
    for stance, key, rng, names in ((Stance.LEFT, "alpha_left_support_deg5", "left_support", left),
                                    (Stance.RIGHT, "alpha_right_support_deg3", "right_support", right)):
        outputs = output_matrices(model, names, stance, q_minus[stance])
        roll = None
        if outputs.uses_roll:
            raise ValueError("the reference orbit has no q2*(theta) fit; load it with selection='actuated' "
                             "and use Gait.with_outputs with roll profiles")
        lo, hi = data["theta_range"][rng]
        phases[stance] = PhaseSpec(stance, np.array(data[key]), float(lo), float(hi), outputs, roll)
    return Gait(params, phases, q_minus, dq_minus, (left, right), source=str(path))


ROLL_KNOT_SPACING = 0.002  # rad of theta between the knots of q2*(theta) (~170 per step)


def orbit_roll_profiles(gait: Gait, options=None) -> dict:
    """q2*(theta) of each phase from the gait's own nominal steps (exact to the integrator).

    Each phase is run from the impact of the previous phase's nominal pre-impact state with
    the actuated outputs (on the orbit every selection gives the same motion).
    """
    from dataclasses import replace as _replace

    from asym_biped_env.constraints.virtual import theta_of
    from asym_biped_env.hybrid.step import StepOptions, simulate_step

    base = gait.with_outputs("actuated")
    options = _replace(options or StepOptions(), record=True)
    model = gait.model
    rolls = {}
    for stance in (Stance.LEFT, Stance.RIGHT):
        prev = stance.other
        imp = model.impact(base.q_minus[prev], base.dq_minus[prev], prev)
        result = simulate_step(model, base.phase(stance), imp.q_plus, imp.dq_plus, options=options)
        q = result.trajectory["q"]
        theta = np.append(theta_of(q), theta_of(result.q_minus))
        q2 = np.append(q[:, 1], result.q_minus[1])
        keep = np.concatenate([np.diff(theta) > 1e-9, [True]])
        theta, q2 = theta[keep], q2[keep]
        # Knots about every ROLL_KNOT_SPACING in theta, always the first and the last sample.
        idx = np.unique(np.searchsorted(theta, np.arange(theta[0], theta[-1], ROLL_KNOT_SPACING)))
        idx = idx[theta[-1] - theta[idx] > 0.5 * ROLL_KNOT_SPACING]  # no knot crowding the last
        idx = np.append(idx, len(theta) - 1)
        rolls[stance] = RollProfile(theta[idx], q2[idx])
    return rolls
