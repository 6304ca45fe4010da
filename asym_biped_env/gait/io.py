"""The gait file format and ``load_gait``: the shipped gaits are in ``gait/data`` (:data:`GAITS`).

A gait file holds the parameters it was designed for, per phase the Bezier coefficients and
theta range, the q2*(theta) profile (spline knots), the fixed points ``z1*``, ``z2*`` and the
full pre-impact states, the default heuristic output selection, and a design record.
"""

from __future__ import annotations

import json
import pathlib
from importlib import resources

import numpy as np

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.outputs import OutputSelection, output_matrices, resolve_selection
from asym_biped_env.constraints.virtual import PhaseSpec, RollProfile
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams

__all__ = ["FORMAT", "DEFAULT_GAIT", "GAITS", "gait_path", "gait_to_dict", "save_gait", "load_gait",
           "gait_from_dict", "GaitMismatchError"]

FORMAT = "asym-biped-gait/1"
_KEYS = {Stance.LEFT: "left", Stance.RIGHT: "right"}


# The shipped gaits, by name: their files in the package data.
GAITS = {
    "default": "default_gait.json",  # x1^- free, robust under the periodic LQR (gait.pipeline.design_default_gait)
    "paper-x1": "paper_x1_gait.json",  # x1^- at the paper's published value (gait.pipeline.design_paper_x1_gait)
}


def _data_path(name: str) -> pathlib.Path:
    return pathlib.Path(str(resources.files("asym_biped_env.gait") / "data" / GAITS[name]))


def _default_path() -> pathlib.Path:
    return _data_path("default")


DEFAULT_GAIT = _default_path()


def gait_path(gait: str | pathlib.Path | None) -> pathlib.Path:
    """The file of a shipped gait's name (:data:`GAITS`), or a path as it is; None: the default."""
    if gait is None:
        return _default_path()
    if isinstance(gait, str) and gait in GAITS:
        return _data_path(gait)
    path = pathlib.Path(gait)
    if isinstance(gait, str) and path.suffix != ".json" and len(path.parts) == 1 and not path.exists():
        raise ValueError(f"unknown gait {gait!r}: the shipped gaits are {sorted(GAITS)}, or give a gait file's path")
    return path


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
              outputs: OutputSelection = "heuristic") -> Gait:
    """Load a gait: a shipped gait's name (:data:`GAITS`), a gait file's path, or None (the
    default gait), with an output selection.

    ``outputs``: ``"heuristic"`` (the gait's best heuristic selection), ``"paper"`` (C1/C2),
    ``"actuated"``, another named selection, or (left names, right names).
    ``params``: refuse the gait unless it was designed for these parameters.
    """
    path = gait_path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"no gait file at {path}") from None
    return gait_from_dict(data, params, outputs, source=path)


def gait_from_dict(data: dict, params: BipedParams | None = None, outputs: OutputSelection = "heuristic",
                   source: str | pathlib.Path = "gait data") -> Gait:
    """The Gait of a gait file's content (:func:`load_gait` without the file); ``source`` names
    it in errors and in ``Gait.source``."""
    name = pathlib.Path(source).name
    if data.get("format") != FORMAT:
        raise ValueError(f"{source} is not a gait file of format {FORMAT!r} (found {data.get('format')!r})")
    designed = BipedParams.from_dict(data["params"])
    if params is not None:
        if not isinstance(params, BipedParams):
            raise TypeError(f"params must be a BipedParams, found {type(params).__name__}")
        if params != designed:
            diff = {k: (v, getattr(designed, k)) for k, v in params.to_dict().items() if v != getattr(designed, k)}
            raise GaitMismatchError(
                f"the gait {name} was designed for other parameters (yours vs the gait's: {diff}); "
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
    return Gait(designed, phases, q_minus, dq_minus, selection, source=str(source), design=data.get("design", {}))
