"""A period-2 gait: the virtual constraints of both support phases and their fixed points."""

from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.outputs import OutputSelection, output_matrices, resolve_selection
from asym_biped_env.constraints.virtual import PhaseSpec, RollProfile
from asym_biped_env.coordinates import Stance, section_coordinates
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams

__all__ = ["Gait", "gait_from_reference_orbit"]


@dataclass(frozen=True)
class Gait:
    """Both phases' constraints (v = 1 left, v = 2 right) and the nominal pre-impact states."""

    params: BipedParams
    phases: dict[Stance, PhaseSpec]
    q_minus: dict  # Stance -> (8,) nominal pre-impact configuration at the end of that phase
    dq_minus: dict  # Stance -> (8,) nominal pre-impact velocities
    selection: tuple  # (left names, right names)
    source: str = ""
    design: dict = field(default_factory=dict, compare=False)  # the design record of a gait file

    @property
    def model(self) -> BipedModel:
        return BipedModel(self.params)

    def phase(self, stance: Stance | int) -> PhaseSpec:
        return self.phases[Stance(stance)]

    def z_star(self, stance: Stance | int) -> NDArray:
        """Nominal section coordinate (q2, dtheta, dq2) at the end of phase ``stance``."""
        q, dq = self.q_minus[Stance(stance)], self.dq_minus[Stance(stance)]
        return section_coordinates(q, dq)

    def with_outputs(self, selection: OutputSelection, rolls: dict[Stance, RollProfile] | None = None) -> Gait:
        """The same orbit with another output selection (named, or (left, right) name lists).

        ``rolls`` maps Stance -> RollProfile; needed when the selection uses q2.
        """
        left, right = resolve_selection(selection)
        model = self.model
        phases: dict[Stance, PhaseSpec] = {}
        for stance, names in ((Stance.LEFT, left), (Stance.RIGHT, right)):
            ph = self.phases[stance]
            outputs = output_matrices(model, names, stance, self.q_minus[stance])
            roll = (rolls or {}).get(stance, ph.roll)
            phases[stance] = replace(ph, outputs=outputs, roll=roll if outputs.uses_roll else ph.roll)
        return replace(self, phases=phases, selection=(left, right))


def gait_from_reference_orbit(path: str | pathlib.Path, params: BipedParams | None = None,
                              selection: OutputSelection = "actuated") -> Gait:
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
