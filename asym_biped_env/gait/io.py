"""The gait file format and ``load_gait``: the shipped gait is ``gait/data/default_gait.json``.

A gait file holds the parameters it was designed for, per phase the Bezier coefficients and
theta range, the q2*(theta) profile (spline knots), the fixed points ``z1*``, ``z2*`` and the
full pre-impact states, the default heuristic output selection, and a design record.
"""

from __future__ import annotations

import json
import pathlib
from importlib import resources

import numpy as np

from asym_biped_env.constraints.outputs import output_matrices, resolve_selection
from asym_biped_env.constraints.virtual import PhaseSpec, RollProfile
from asym_biped_env.gait.gait import Gait
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams

__all__ = ["FORMAT", "DEFAULT_GAIT", "gait_to_dict", "save_gait", "load_gait", "GaitMismatchError"]

FORMAT = "asym-biped-gait/1"
_KEYS = {Stance.LEFT: "left", Stance.RIGHT: "right"}


def _default_path() -> pathlib.Path:
    return pathlib.Path(str(resources.files("asym_biped_env.gait") / "data" / "default_gait.json"))


DEFAULT_GAIT = _default_path()


class GaitMismatchError(ValueError):
    """The gait was designed for other robot parameters."""


def gait_to_dict(gait: Gait, rolls: dict, heuristic: tuple, design: dict | None = None) -> dict:
    """Serialise a gait (actuated-output phases), its q2* profiles and its default heuristic selection."""
    phases = {}
    for stance, key in _KEYS.items():
        ph = gait.phase(stance)
        phases[key] = {"degree": ph.degree, "alpha": ph.alpha.tolist(), "theta_ini": float(ph.theta_ini),
                       "theta_f": float(ph.theta_f), "roll": rolls[stance].to_dict()}
    return {
        "format": FORMAT,
        "params": gait.params.to_dict(),
        "phases": phases,
        "x_minus": {key: {"q": gait.q_minus[s].tolist(), "dq": gait.dq_minus[s].tolist()} for s, key in _KEYS.items()},
        "z_star": {key: gait.z_star(s).tolist() for s, key in _KEYS.items()},
        "heuristic_outputs": {"left": list(heuristic[0]), "right": list(heuristic[1])},
        "design": design or {},
    }


def save_gait(path: str | pathlib.Path, data: dict) -> None:
    pathlib.Path(path).write_text(json.dumps(data, indent=1) + "\n")


def load_gait(path: str | pathlib.Path | None = None, params: BipedParams | None = None,
              outputs="heuristic") -> Gait:
    """Load a gait file (default: the shipped gait) with an output selection.

    ``outputs``: ``"heuristic"`` (the gait's best heuristic selection), ``"paper"`` (C1/C2),
    ``"actuated"``, another named selection, or (left names, right names).
    ``params``: refuse the gait unless it was designed for these parameters.
    """
    path = _default_path() if path is None else pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"no gait file at {path}") from None
    if data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a gait file of format {FORMAT!r} (found {data.get('format')!r})")
    designed = BipedParams.from_dict(data["params"])
    if params is not None:
        if not isinstance(params, BipedParams):
            raise TypeError(f"params must be a BipedParams, found {type(params).__name__}")
        if params != designed:
            diff = {k: (v, getattr(designed, k)) for k, v in params.to_dict().items() if v != getattr(designed, k)}
            raise GaitMismatchError(
                f"the gait {path.name} was designed for other parameters (yours vs the gait's: {diff}); "
                f"design a gait for yours with `asym-biped gait design --params PARAMS.json --out GAIT.json`")
    if isinstance(outputs, str) and outputs == "heuristic":
        selection = (tuple(data["heuristic_outputs"]["left"]), tuple(data["heuristic_outputs"]["right"]))
    else:
        selection = resolve_selection(outputs)
    model = BipedModel(designed)
    q_minus, dq_minus, phases = {}, {}, {}
    for stance, key in _KEYS.items():
        q_minus[stance] = np.array(data["x_minus"][key]["q"])
        dq_minus[stance] = np.array(data["x_minus"][key]["dq"])
    for (stance, key), names in zip(_KEYS.items(), selection):
        ph = data["phases"][key]
        outputs_v = output_matrices(model, names, stance, q_minus[stance])
        phases[stance] = PhaseSpec(stance, np.array(ph["alpha"]), ph["theta_ini"], ph["theta_f"], outputs_v,
                                   RollProfile.from_dict(ph["roll"]))
    return Gait(designed, phases, q_minus, dq_minus, selection, source=str(path), design=data.get("design", {}))
