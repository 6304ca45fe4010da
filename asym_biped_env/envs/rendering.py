"""Stick-figure rendering of the biped (side and front views), with matplotlib imported lazily."""

from __future__ import annotations

import numpy as np

from asym_biped_env.model.biped import BipedModel, Stance

__all__ = ["render_stick_figure"]


def render_stick_figure(model: BipedModel, q: np.ndarray, stance: Stance, size=(640, 320)) -> np.ndarray:
    """(H, W, 3) uint8: side view (walking axis, up) and front view (lateral, up)."""
    try:
        # Figure + the Agg canvas directly: no pyplot, and the user's backend is left alone.
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            'rendering needs matplotlib: install it with `pip install "asym-biped[plot]"`') from exc
    pts = model.skeleton(q, stance)  # foot, knee, hip, swing hip, swing knee, swing foot, torso end
    masses = model.mass_positions(q, stance)
    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    chains = [(0, 1, 2), (2, 3), (3, 4, 5)]
    torso = (0.5 * (pts[2] + pts[3]), pts[6])
    for k, (axis, title) in enumerate(((0, "side (x: walking axis)"), (1, "front (y: lateral)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        sign = -1.0 if axis == 0 else 1.0  # the robot walks toward -x: draw it walking right
        for chain, color in zip(chains, ("tab:blue", "tab:gray", "tab:orange")):
            ax.plot(sign * pts[list(chain), axis], pts[list(chain), 2], "-o", color=color, lw=2, ms=3)
        ax.plot(sign * np.array([torso[0][axis], torso[1][axis]]), [torso[0][2], torso[1][2]], "-", color="k", lw=3)
        ax.scatter(sign * masses[:, axis], masses[:, 2], s=18, color="k", zorder=3)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlim(-0.45, 0.45)
        ax.set_ylim(-0.05, 0.65)
        ax.set_aspect("equal")
        ax.set_title(f"{title}, {stance.name.lower()} support", fontsize=8)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return image
