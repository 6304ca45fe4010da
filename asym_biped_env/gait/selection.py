"""Output selection as a feature: rank controlled-variable sets on a gait.

Two figures decide whether a selection is usable on a gait:

* the **decoupling margin**: the smallest singular value of ``(dy/dq) D^-1 B`` along the
  nominal orbit. Where it reaches zero the zero dynamics does not exist (``cond(M13)``
  alone does not tell);
* the **spectral radius** of the restricted Poincare map ``A = A_2 A_1``.

On the orbit every selection produces the same motion; they differ only in how a roll error
``q2 - q2*(theta)`` is fed into the joints, ``N = M13^-1 M12``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.outputs import (
    ACTUATED,
    PAPER_C1,
    PAPER_C2,
    WALKING_COM,
    M13ConditionError,
    OutputSelection,
    output_matrices,
    resolve_selection,
)
from asym_biped_env.coordinates import N_Q, N_U, Stance, theta_of
from asym_biped_env.hybrid.step import StepOptions, simulate_steps

__all__ = ["CANDIDATE_SELECTIONS", "decoupling_along_orbit", "decoupling_profile", "decoupling_collapse",
           "rank_output_selections", "format_ranking"]


def _swap(names: Sequence[str], old: str, new: str) -> tuple[str, ...]:
    return tuple(new if n == old else n for n in names)


CANDIDATE_SELECTIONS = {
    "actuated": (ACTUATED, ACTUATED),
    "paper (C1, C2)": (PAPER_C1, PAPER_C2),
    "paper, walking-axis x_cm": (_swap(PAPER_C1, "x_cm", "x_cm_walk"), _swap(PAPER_C2, "x_cm", "x_cm_walk")),
    "walking_com (q3 -> x_cm_walk)": (WALKING_COM, WALKING_COM),
    "walking_com left only": (WALKING_COM, ACTUATED),
    "walking_com right only": (ACTUATED, WALKING_COM),
    "lateral com (q3 -> x_cm)": (_swap(ACTUATED, "q3", "x_cm"), _swap(ACTUATED, "q3", "x_cm")),
    "torso roll (q5 -> q_Tor_F)": (_swap(ACTUATED, "q5", "q_Tor_F"), _swap(ACTUATED, "q5", "q_Tor_F")),
    "torso pitch (q3 -> q_Tor_L)": (_swap(ACTUATED, "q3", "q_Tor_L"), _swap(ACTUATED, "q3", "q_Tor_L")),
}


def _orbit_options(options: StepOptions | None) -> StepOptions:
    """Permissive limits: the figures are measured, not enforced."""
    base = options or StepOptions()
    return replace(base, friction_coefficient=1e9, min_normal_force=-1e9, decoupling_tolerance=1e-12,
                   scuff_tolerance=0.05, fall_height=1e-3, record=False)


def decoupling_along_orbit(gait: Gait, options: StepOptions | None = None) -> dict:
    """Smallest singular value of the decoupling matrix along each nominal step of ``gait``."""
    model = gait.model
    opts = _orbit_options(options)
    margins = {}
    for stance in (Stance.LEFT, Stance.RIGHT):
        prev = stance.other
        imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
        r = simulate_steps(model, gait.phase(stance), imp.q_plus[None], imp.dq_plus[None], options=opts)
        margins[stance] = float(r.min_decoupling_sigma[0])
    return margins


def decoupling_profile(gait: Gait, selection: OutputSelection, stance: Stance | int, record_dt: float = 5e-4) -> dict:
    """The decoupling matrix ``M13 (dy/dq) D^-1 B`` of ``selection`` along the gait's nominal
    step, every ``record_dt`` s of the dense output of the actuated outputs' step (on the orbit
    every selection yields that motion): s, its smallest singular value, its determinant, and
    the roll-rate ratio dq2/dtheta.

    On the orbit phi' = (dq_a + N dq2) / dtheta, so the matrix depends on the roll rate through
    N: by the matrix determinant lemma its determinant is affine in phi'."""
    stance = Stance(stance)
    model, prev = gait.model, stance.other
    left, right = resolve_selection(selection)
    outputs = output_matrices(model, left if stance == Stance.LEFT else right, stance, gait.q_minus[stance])
    imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
    opts = replace(_orbit_options(None), record=True, record_dt=record_dt)
    trajectory = simulate_steps(model, gait.with_outputs("actuated").phase(stance), imp.q_plus[None],
                                imp.dq_plus[None], options=opts).trajectory
    assert trajectory is not None  # recorded
    q, dq = trajectory["q"], trajectory["dq"]
    dtheta = theta_of(dq)
    D, H = model.dynamics(q, dq, stance)
    X = np.linalg.solve(D, np.concatenate([np.broadcast_to(model.actuation_matrix, (len(q), N_Q, N_U)),
                                           H[:, :, None]], axis=2))
    dphi = (dq[:, 2:] + outputs.N * dq[:, 1:2]) / dtheta[:, None]
    # J X for J = d ytil / dq (motion.output_jacobian_times, batched)
    JX = X[:, 2:] + outputs.N[:, None] * X[:, 1:2] + dphi[:, :, None] * (X[:, 0:1] + 0.5 * X[:, 2:3])
    A = outputs.M13 @ JX[:, :, :N_U]
    return {"s": trajectory["s"], "sigma": np.linalg.svd(A, compute_uv=False)[:, -1], "det": np.linalg.det(A),
            "roll_rate": dq[:, 1] / dtheta}


def decoupling_collapse(gait: Gait, selection: OutputSelection, record_dt: float = 5e-4) -> dict:
    """Per phase: where the decoupling matrix of ``selection`` is closest to singular along the
    gait's nominal step, and where its determinant and the roll rate change sign."""
    out = {}
    for stance in (Stance.LEFT, Stance.RIGHT):
        p = decoupling_profile(gait, selection, stance, record_dt)
        s, k = p["s"], int(np.argmin(p["sigma"]))

        def sign_changes(v: NDArray[np.float64], s: NDArray[np.float64] = s) -> list[float]:
            return s[1:][np.sign(v[1:]) != np.sign(v[:-1])].round(4).tolist()

        out[stance.name.lower()] = {"min_sigma": float(p["sigma"][k]), "at_s": float(s[k]),
                                    "det_at_start": float(p["det"][0]), "det_at_end": float(p["det"][-1]),
                                    "det_sign_changes_at_s": sign_changes(p["det"]),
                                    "roll_rate_sign_changes_at_s": sign_changes(p["roll_rate"])}
    return out


def rank_output_selections(gait: Gait, selections: dict | None = None, options: StepOptions | None = None,
                           zero_dynamics_tolerance: float = 1e-3) -> list[dict]:
    """One row per selection: decoupling margins, rho(A) and eigenvalues; sorted by rho.

    A selection whose decoupling margin is below ``zero_dynamics_tolerance`` has no zero
    dynamics along the orbit; its rho is not computed.
    """
    from asym_biped_env.poincare import poincare_jacobian, spectral_radius

    selections = CANDIDATE_SELECTIONS if selections is None else selections
    rows = []
    for name, selection in selections.items():
        row = {"name": name, "left": list(selection[0]), "right": list(selection[1])}
        try:
            g = gait.with_outputs(selection)
        except (M13ConditionError, ValueError) as exc:
            rows.append({**row, "error": str(exc), "rho": np.inf})
            continue
        margins = decoupling_along_orbit(g, options)
        row.update(sigma_left=margins[Stance.LEFT], sigma_right=margins[Stance.RIGHT],
                   cond_M13_left=g.phase(Stance.LEFT).outputs.condition_M13,
                   cond_M13_right=g.phase(Stance.RIGHT).outputs.condition_M13,
                   N_left=g.phase(Stance.LEFT).outputs.N.tolist(), N_right=g.phase(Stance.RIGHT).outputs.N.tolist())
        if min(margins.values()) < zero_dynamics_tolerance:
            rows.append({**row, "error": "singular decoupling matrix along the orbit (no zero dynamics)",
                         "rho": np.inf})
            continue
        try:
            A, _, _ = poincare_jacobian(g, options=options)
        except RuntimeError as exc:
            rows.append({**row, "error": str(exc), "rho": np.inf})
            continue
        eig = np.linalg.eigvals(A)
        rows.append({**row, "rho": spectral_radius(A), "eigenvalues": [complex(e) for e in eig], "A": A.tolist()})
    rows.sort(key=lambda r: r["rho"])
    return rows


def format_ranking(rows: list[dict]) -> str:
    """A markdown table of :func:`rank_output_selections`."""
    lines = ["| selection | rho(A) | |eigenvalues| | sigma_min left | sigma_min right | note |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        rho = "n/a" if not np.isfinite(r["rho"]) else f"{r['rho']:.3f}"
        eig = ", ".join(f"{abs(e):.3f}" for e in r.get("eigenvalues", []))
        sl = f"{r['sigma_left']:.3f}" if "sigma_left" in r else "n/a"
        sr = f"{r['sigma_right']:.3f}" if "sigma_right" in r else "n/a"
        lines.append(f"| {r['name']} | {rho} | {eig} | {sl} | {sr} | {r.get('error', '')} |")
    return "\n".join(lines)
