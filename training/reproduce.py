"""``asym-biped reproduce``: the paper's closed-loop results on this model (Sect. 4, Figs. 6-7).

Every walk starts at the end of right support at ``z_2* + d`` with the paper's perturbation
``d = (0.01 rad, 0.05 rad/s, 0.05 rad/s)`` and runs 25 cycles (50 steps):

* ``closed_loop``: the default reference controller (the periodic LQR) on the heuristic outputs;
* ``paper_design_closed_loop``: Eq. 42 as printed;
* ``open_loop``: beta = 0 on the heuristic outputs;
* ``actuated_closed_loop``: the actuated outputs with no event feedback (Fig. 7);
* ``full_order_closed_loop``: the reference controller on the full-order model (finite epsilon).

``paper_results.json`` holds exactly :data:`RESULT_KEYS`; ``details.json`` adds the figures
reported beside them (largest |beta|, basins, eigenvalues, gains, the walks from the corners
of 1-3x the box, where the paper's C1/C2 decoupling collapses) and the same walks from a tenth
of the perturbation.
"""

from __future__ import annotations

import json
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from asym_biped_env.hybrid.walk import WalkResult, walk
from asym_biped_env.model.biped import Stance
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS

if TYPE_CHECKING:
    from asym_biped_env.constraints.gait import Gait
    from asym_biped_env.poincare import PhaseJacobians
    from controllers.event_based import EventBasedController

__all__ = ["RESULT_KEYS", "reproduce", "basin_scale", "plot_phase_portraits"]

RESULT_KEYS = ("rho_A_heuristic", "rho_A_actuated", "A", "A_actuated", "m1", "m2", "Ae", "rho_Ae", "Ae_default",
               "rho_Ae_default", "closed_loop", "paper_design_closed_loop", "open_loop", "actuated_closed_loop",
               "full_order_closed_loop")

N_CYCLES = PAPER_WALK_STEPS // 2
BASIN_SEARCH_SCALES = (0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
SMALL_SCALE = 0.1
CORNER_SCALES = (1.0, 2.0, 3.0)  # x the paper's box: its corners, the 3x aim of the robust gait


def _converging(result: WalkResult) -> dict:
    return {"cycles": result.completed // 2, "initial_deviation": result.initial_deviation,
            "final_deviation": result.final_deviation}


def basin_scale(gait, policy, n_steps: int = 2 * N_CYCLES, scales=BASIN_SEARCH_SCALES, mode: str = "hzd",
                tolerance: float = 1e-3) -> float:
    """The largest scale s of the paper's perturbation (over ``scales``, increasing) from which
    the walk completes ``n_steps`` steps and ends within ``tolerance`` of the fixed point,
    with every smaller scale recovering too; 0 if none does."""
    best = 0.0
    for s in scales:
        r = walk(gait, policy, deviation=s * PAPER_PERTURBATION, n_steps=n_steps, mode=mode)
        if r.failure is not None or not r.final_deviation < tolerance:
            break
        best = s
    return best


@dataclass(frozen=True)
class _Designs:
    """The gait on the heuristic and the actuated outputs, their phase Jacobians and cycle maps
    (Eq. 22), and the paper's and the default event-based designs on the heuristic outputs."""

    heuristic: Gait
    actuated: Gait
    jacobians: tuple[PhaseJacobians, PhaseJacobians]  # (left, right) support, heuristic outputs
    jacobians_actuated: tuple[PhaseJacobians, PhaseJacobians]
    A: np.ndarray
    A_actuated: np.ndarray
    paper: EventBasedController
    default: EventBasedController


def _designs(gait_path: str | pathlib.Path | None) -> _Designs:
    from asym_biped_env.gait.io import load_gait
    from asym_biped_env.poincare import phase_jacobians
    from controllers.event_based import EventBasedController

    heuristic = load_gait(gait_path, outputs="heuristic")
    actuated = load_gait(gait_path, outputs="actuated")
    jac_h = (phase_jacobians(heuristic, Stance.LEFT), phase_jacobians(heuristic, Stance.RIGHT))
    jac_a = (phase_jacobians(actuated, Stance.LEFT), phase_jacobians(actuated, Stance.RIGHT))
    return _Designs(heuristic=heuristic, actuated=actuated, jacobians=jac_h, jacobians_actuated=jac_a,
                    A=jac_h[1].A @ jac_h[0].A,  # Eq. (22)
                    A_actuated=jac_a[1].A @ jac_a[0].A,
                    paper=EventBasedController(heuristic, design="paper", jacobians=jac_h),
                    default=EventBasedController(heuristic, jacobians=jac_h))


def _paper_walks(d: _Designs, n_steps: int, log: Callable[[str], None]) -> dict[str, WalkResult]:
    """The walks of :data:`RESULT_KEYS` from the paper's perturbation."""
    walks = {
        "closed_loop": walk(d.heuristic, d.default.beta, n_steps=n_steps),
        "paper_design_closed_loop": walk(d.heuristic, d.paper.beta, n_steps=n_steps),
        "open_loop": walk(d.heuristic, None, n_steps=n_steps),
        "actuated_closed_loop": walk(d.actuated, None, n_steps=n_steps),
    }
    log("HZD walks done")
    walks["full_order_closed_loop"] = walk(d.heuristic, d.default.beta, n_steps=n_steps, mode="full")
    log("full-order walk done")
    return walks


def _paper_results(d: _Designs, walks: dict[str, WalkResult]) -> dict:
    """``paper_results.json``: exactly :data:`RESULT_KEYS`."""
    from asym_biped_env.poincare import spectral_radius

    results = {
        "rho_A_heuristic": spectral_radius(d.A),
        "rho_A_actuated": spectral_radius(d.A_actuated),
        "A": d.A.tolist(),
        "A_actuated": d.A_actuated.tolist(),
        "m1": d.paper.m[0],
        "m2": d.paper.m[1],
        "Ae": d.paper.A_closed.tolist(),
        "rho_Ae": d.paper.rho_closed,
        "Ae_default": d.default.A_closed.tolist(),
        "rho_Ae_default": d.default.rho_closed,
        "closed_loop": _converging(walks["closed_loop"]),
        "paper_design_closed_loop": {**_converging(walks["paper_design_closed_loop"]),
                                     "steps_before_fall": walks["paper_design_closed_loop"].steps_before_fall},
        "open_loop": {"steps_before_fall": walks["open_loop"].steps_before_fall},
        "actuated_closed_loop": {"steps_before_fall": walks["actuated_closed_loop"].steps_before_fall},
        "full_order_closed_loop": _converging(walks["full_order_closed_loop"]),
    }
    assert tuple(results) == RESULT_KEYS
    return results


def _design_details(d: _Designs, walks: dict[str, WalkResult]) -> dict:
    """The figures ``details.json`` reports beside the paper's: eigenvalues, gains, largest |beta|."""
    from asym_biped_env.gait.selection import decoupling_collapse

    return {
        "gait": str(d.heuristic.source),
        "heuristic_outputs": [list(s) for s in d.heuristic.selection],
        "eigenvalues_A": [[e.real, e.imag] for e in np.linalg.eigvals(d.A)],
        "eigenvalues_A_actuated": [[e.real, e.imag] for e in np.linalg.eigvals(d.A_actuated)],
        "F_singular_values": {s.name.lower(): np.linalg.svd(j.F, compute_uv=False).tolist()
                              for s, j in zip((Stance.LEFT, Stance.RIGHT), d.jacobians)},
        "designs": {"paper": d.paper.summary(), "default": d.default.summary()},
        "max_abs_beta": {"paper": walks["paper_design_closed_loop"].max_abs_beta,
                         "default": walks["closed_loop"].max_abs_beta},
        "failures": {k: w.failure for k, w in walks.items()},
        "perturbation": PAPER_PERTURBATION.tolist(),
        # Why there is no gait for the paper's C1/C2: where their decoupling matrix collapses.
        "paper_outputs_decoupling": decoupling_collapse(d.heuristic, "paper"),
    }


def _small_perturbation_walks(d: _Designs, actuated_reference: EventBasedController, n_steps: int) -> dict:
    """The same experiments from :data:`SMALL_SCALE` of the perturbation, inside the shipped
    gait's basin, plus the reference design on the actuated outputs."""
    small = SMALL_SCALE * PAPER_PERTURBATION
    small_walks = {
        "closed_loop": walk(d.heuristic, d.default.beta, small, n_steps),
        "paper_design_closed_loop": walk(d.heuristic, d.paper.beta, small, n_steps),
        "open_loop": walk(d.heuristic, None, small, n_steps),
        "actuated_closed_loop": walk(d.actuated, None, small, n_steps),
        "actuated_event_based": walk(d.actuated, actuated_reference.beta, small, n_steps),
        "full_order_closed_loop": walk(d.heuristic, d.default.beta, small, n_steps, mode="full"),
    }
    return {name: {"steps_completed": w.completed, "failure": w.failure, "final_deviation": w.final_deviation,
                   "max_abs_beta": w.max_abs_beta} for name, w in small_walks.items()}


def _box_corner_walks(d: _Designs, n_steps: int) -> dict:
    """The closed loop from the 8 corners of growing boxes (the robust design's check): where it fails first."""
    from asym_biped_env.gait.robust import box_corners

    corners = {}
    for scale in CORNER_SCALES:
        walks_from_corners = [(c, walk(d.heuristic, d.default.beta, c, n_steps)) for c in box_corners(scale)]
        corners[f"x{scale:g}"] = [{"deviation": c.tolist(), "steps_completed": w.completed, "failure": w.failure}
                                  for c, w in walks_from_corners]
    return corners


def _basins(d: _Designs, n_steps: int) -> dict:
    return {"paper": basin_scale(d.heuristic, d.paper.beta, n_steps),
            "default": basin_scale(d.heuristic, d.default.beta, n_steps),
            "open_loop": basin_scale(d.heuristic, None, n_steps),
            "basin_scales_tried": list(BASIN_SEARCH_SCALES)}


def _plot_figures(d: _Designs, actuated_reference: EventBasedController, n_steps: int, out: pathlib.Path) -> None:
    """The Fig. 6/7 phase portraits, from a tenth of the perturbation: from the full one every
    walk ends within two steps. Recorded walks are the same walks: the default integrator,
    sampled every 1 ms on its dense output."""
    small = SMALL_SCALE * PAPER_PERTURBATION
    title = f" ({SMALL_SCALE} x the paper's perturbation)"
    policies = {"closed_loop": (d.heuristic, d.default.beta), "open_loop": (d.heuristic, None),
                "actuated_closed_loop": (d.actuated, None),
                "actuated_event_based": (d.actuated, actuated_reference.beta)}
    recorded = {k: walk(g, pol, small, n_steps, record=True) for k, (g, pol) in policies.items()}
    nominal = walk(d.heuristic, None, deviation=np.zeros(3), n_steps=2, record=True)
    nominal_a = walk(d.actuated, None, deviation=np.zeros(3), n_steps=2, record=True)
    for name, nom, file, label in (
            ("closed_loop", nominal, "fig6_closed_loop_heuristic.png", "Heuristic outputs, event-based (default)"),
            ("open_loop", nominal, "fig6_open_loop_heuristic.png", "Heuristic outputs, beta = 0"),
            ("actuated_closed_loop", nominal_a, "fig7_actuated_no_feedback.png", "Actuated outputs, beta = 0"),
            ("actuated_event_based", nominal_a, "fig7_actuated_event_based.png", "Actuated outputs, event-based")):
        plot_phase_portraits(recorded[name], nom, out / file, label + title)


def reproduce(out_dir: str | pathlib.Path, gait_path: str | pathlib.Path | None = None, n_cycles: int = N_CYCLES,
              plots: bool = True, basins: bool = True, verbose: bool = False) -> dict:
    """Run every experiment and write ``paper_results.json``, ``details.json`` and the figures;
    the contents of ``paper_results.json``."""
    from asym_biped_env.poincare import spectral_radius
    from controllers.event_based import EventBasedController

    t0 = time.perf_counter()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_steps = 2 * n_cycles

    def log(msg: str) -> None:
        if verbose:
            print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)

    d = _designs(gait_path)
    log(f"rho(A) heuristic {spectral_radius(d.A):.4f}, actuated {spectral_radius(d.A_actuated):.4f}")
    walks = _paper_walks(d, n_steps, log)
    results = _paper_results(d, walks)
    details = _design_details(d, walks)
    actuated_reference = EventBasedController(d.actuated, jacobians=d.jacobians_actuated)
    details[f"perturbation_x{SMALL_SCALE}"] = _small_perturbation_walks(d, actuated_reference, n_steps)
    log(f"x{SMALL_SCALE}: {details[f'perturbation_x{SMALL_SCALE}']}")
    details["box_corners"] = _box_corner_walks(d, n_steps)
    log(f"box corners: {[sum(w['steps_completed'] == n_steps for w in v) for v in details['box_corners'].values()]}")
    if basins:
        details["basin_scale"] = _basins(d, n_steps)
        log(f"basins {details['basin_scale']}")
    details["runtime_s"] = time.perf_counter() - t0
    (out / "paper_results.json").write_text(json.dumps(results, indent=1, default=_json) + "\n")
    (out / "details.json").write_text(json.dumps(details, indent=1, default=_json) + "\n")
    if plots:
        _plot_figures(d, actuated_reference, n_steps, out)
    return results


def _json(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not serialisable: {type(value).__name__}")


def plot_phase_portraits(result: WalkResult, nominal: WalkResult, path, title: str) -> pathlib.Path:
    """theta-dtheta and q2-dq2 portraits of a recorded walk (Fig. 6/7 analogues): impacts as
    thin lines joining the pre- and post-impact points, the nominal orbit in red."""
    from asym_biped_env.gait.plots import require_matplotlib

    plt = require_matplotlib()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, (x, y, xl, yl) in zip(axes, (("theta", "dtheta", "θ (rad)", "θ̇ (rad/s)"),
                                         ("q2", "dq2", "q2 (rad)", "q̇2 (rad/s)"))):
        prev = None
        for tr in result.trajectories:
            ax.plot(tr[x], tr[y], color="tab:blue", lw=0.8)
            if prev is not None:
                ax.plot([prev[0], tr[x][0]], [prev[1], tr[y][0]], color="0.6", lw=0.5)
            prev = (tr[x][-1], tr[y][-1])
        for tr in nominal.trajectories:
            ax.plot(tr[x], tr[y], color="red", lw=1.6)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
    n = result.completed
    status = f"{n} steps" + (f", fell: {result.failure}" if result.failure else "")
    fig.suptitle(f"{title} ({status})")
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
