"""Figures of a gait, the analogues of the paper's Figs. 3-5 (needs the ``plot`` extra)."""

from __future__ import annotations

import pathlib
from types import ModuleType
from typing import Any

import numpy as np

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.coordinates import Stance, theta_of
from asym_biped_env.hybrid.step import StepOptions, simulate_step

__all__ = ["two_step_trajectory", "plot_gait", "require_matplotlib"]


def require_matplotlib() -> ModuleType:
    """Import matplotlib with the Agg backend, or fail with the install command."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            'plotting needs matplotlib: install it with `pip install "asym-biped[plot]"`') from exc
    return plt


def two_step_trajectory(gait: Gait, options: StepOptions | None = None) -> dict:
    """Left then right support from the nominal impacts, recorded, with time running on."""
    model = gait.model
    options = options or StepOptions()
    from dataclasses import replace

    options = replace(options, record=True)
    out: dict[str, list] = {"t": [], "q": [], "u": [], "grf": [], "foot": [], "stance": [], "boundaries": [0.0]}
    t0 = 0.0
    for stance in (Stance.LEFT, Stance.RIGHT):
        prev = stance.other
        imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
        r = simulate_step(model, gait.phase(stance), imp.q_plus, imp.dq_plus, options=options)
        tr = r.trajectory
        assert tr is not None  # recorded
        out["t"].append(t0 + tr["t"])
        out["q"].append(tr["q"])
        out["u"].append(tr["u"])
        out["grf"].append(tr["grf"])
        out["foot"].append(model.swing_foot_position(tr["q"], stance))
        out["stance"].append(np.full(len(tr["t"]), int(stance)))
        t0 += float(r.step_time)  # a float already: one robot
        out["boundaries"].append(t0)
    return {k: (np.concatenate(v) if k != "boundaries" else np.array(v)) for k, v in out.items()}


def plot_gait(gait: Gait, out_dir: str | pathlib.Path, options: StepOptions | None = None) -> list[pathlib.Path]:
    """Write fig3_joints.png, fig4_torques.png and fig5_forces.png to ``out_dir``."""
    plt = require_matplotlib()
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tr = two_step_trajectory(gait, options)
    paths = []
    for name, draw in (("fig3_joints.png", _draw_joints), ("fig4_torques.png", _draw_torques),
                       ("fig5_forces.png", _draw_forces)):
        fig = draw(plt, tr)
        fig.tight_layout()
        paths.append(out_dir / name)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _mark_steps(ax: Any, tr: dict) -> None:
    """Dotted lines at the impacts between the recorded steps."""
    for b in tr["boundaries"][1:-1]:
        ax.axvline(b, color="k", lw=0.6, ls=":")


def _draw_joints(plt: Any, tr: dict) -> Any:
    t = tr["t"]
    fig, axes = plt.subplots(3, 3, figsize=(11, 7), sharex=True)
    theta = theta_of(tr["q"])
    series = [("theta", theta)] + [(f"q{i + 1}", tr["q"][:, i]) for i in range(8)]
    for ax, (name, y) in zip(axes.flat, series):
        ax.plot(t, y)
        ax.set_title(name + " (rad)")
        _mark_steps(ax, tr)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Fig. 3 analogue: nominal joint profiles over two steps (left, then right support)")
    return fig


def _draw_torques(plt: Any, tr: dict) -> Any:
    t = tr["t"]
    fig, axes = plt.subplots(2, 3, figsize=(11, 5), sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.plot(t, tr["u"][:, i])
        ax.set_title(f"u{i + 1} on q{i + 3} (N m)")
        _mark_steps(ax, tr)
    fig.suptitle("Fig. 4 analogue: torques of the periodic motion")
    return fig


def _draw_forces(plt: Any, tr: dict) -> Any:
    t = tr["t"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 6))
    grf = tr["grf"]
    axes[0, 0].plot(t, grf[:, 0], label="F_x")
    axes[0, 0].plot(t, grf[:, 1], label="F_y")
    axes[0, 0].plot(t, grf[:, 2], label="F_z (normal)")
    axes[0, 0].set_title("ground reaction force on the stance foot (N)")
    axes[0, 0].legend()
    _mark_steps(axes[0, 0], tr)
    ratio = np.hypot(grf[:, 0], grf[:, 1]) / grf[:, 2]
    axes[0, 1].plot(t, ratio)
    axes[0, 1].axhline(0.6, color="r", ls="--", label="mu = 0.6")
    axes[0, 1].set_title("friction ratio |F_t| / F_n")
    axes[0, 1].legend()
    _mark_steps(axes[0, 1], tr)
    foot = tr["foot"]
    for stance, ls in ((1, "-"), (2, "--")):
        k = tr["stance"] == stance
        axes[1, 0].plot(-foot[k, 0], foot[k, 2] * 100, ls, label=f"{Stance(stance).name.lower()} support")
        axes[1, 1].plot(t[k], foot[k, 2] * 100, ls)
    axes[1, 0].set_xlabel("swing tip, distance ahead of the stance foot (m)")
    axes[1, 0].set_ylabel("height (cm)")
    axes[1, 0].set_title("swing-leg tip path")
    axes[1, 0].legend()
    axes[1, 1].set_title("swing tip height (cm)")
    axes[1, 1].set_xlabel("t (s)")
    _mark_steps(axes[1, 1], tr)
    fig.suptitle("Fig. 5 analogue: ground reaction forces and the swing-leg tip")
    return fig
