"""Stick-figure rendering of the walking biped: side, front and oblique 3-D views.

A :class:`Pose` is one configuration in its phase's frame (stance foot at the origin) and the
world position of that stance foot. :class:`WalkTrack` turns the recorded steps of a walk
into poses: each impact moves the origin to the swing foot, so the figure walks across the
ground. The relabeling drops the new stance shin's heading (``docs/conventions.md``,
"Relabeling"); so does the drawing, so a long walk drifts a little in direction. matplotlib
and Pillow are imported when a frame is drawn or a file is written.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.coordinates import Stance
from asym_biped_env.model.biped import BipedModel

if TYPE_CHECKING:  # matplotlib is imported when a frame is drawn
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.axes3d import Axes3D

__all__ = ["Pose", "WalkTrack", "render_frame", "write_animation", "VIEWS"]

VIEWS = ("side", "front", "oblique")
_CHAINS = ((0, 1, 2), (2, 3), (3, 4, 5))  # stance leg, hips, swing leg (indices of skeleton())
_COLOURS = ("tab:blue", "tab:gray", "tab:orange")


@dataclass(frozen=True)
class Pose:
    """A configuration q (8,) of phase ``stance``, its stance foot at ``origin`` (3,) m."""

    q: NDArray
    stance: Stance
    origin: NDArray


@dataclass
class WalkTrack:
    """The poses of a walk: the recorded samples of each step, then the next step's origin."""

    origin: NDArray = field(default_factory=lambda: np.zeros(3))
    pending: list[Pose] = field(default_factory=list)  # drawn by the next render() call

    def reset(self, q: NDArray, stance: Stance) -> Pose:
        self.origin = np.zeros(3)
        self.pending = [Pose(q.copy(), stance, self.origin.copy())]
        return self.pending[0]

    def add_step(self, model: BipedModel, samples: NDArray, stance: Stance, q_minus: NDArray | None) -> None:
        """A step's samples (k, 8) of phase ``stance``; with its pre-impact state ``q_minus``
        (None when the step failed) the next step starts at this step's swing foot."""
        self.pending += [Pose(q.copy(), stance, self.origin.copy()) for q in samples]
        if q_minus is not None:
            foot = model.swing_foot_position(q_minus, stance)
            self.origin = self.origin + np.array([foot[0], foot[1], 0.0])

    def take(self) -> list[Pose]:
        poses, self.pending = self.pending, []
        return poses


def _figure(size: tuple[int, int]) -> tuple[Figure, FigureCanvasAgg]:
    try:
        # Figure + the Agg canvas directly: no pyplot, and the user's backend is left alone.
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            'rendering needs matplotlib: install it with `pip install "asym-biped[plot]"`') from exc
    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    return fig, FigureCanvasAgg(fig)


def _draw_planar(ax: Axes, pts: NDArray, masses: NDArray, axis: int, centre: float) -> None:
    """One view onto the plane (axis, z); the side view is mirrored so that the robot walks right."""
    sign = -1.0 if axis == 0 else 1.0
    for chain, colour in zip(_CHAINS, _COLOURS):
        ax.plot(sign * pts[list(chain), axis], pts[list(chain), 2], "-o", color=colour, lw=2, ms=3)
    hips_mid = 0.5 * (pts[2] + pts[3])
    ax.plot(sign * np.array([hips_mid[axis], pts[6][axis]]), [hips_mid[2], pts[6][2]], "-", color="k", lw=3)
    ax.scatter(sign * masses[:, axis], masses[:, 2], s=18, color="k", zorder=3)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlim(sign * centre - 0.45, sign * centre + 0.45)
    ax.set_ylim(-0.05, 0.65)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def _draw_oblique(ax: Axes3D, pts: NDArray, masses: NDArray, centre: NDArray) -> None:
    for chain, colour in zip(_CHAINS, _COLOURS):
        c = list(chain)
        ax.plot(pts[c, 0], pts[c, 1], pts[c, 2], "-o", color=colour, lw=2, ms=3)
    hips_mid = 0.5 * (pts[2] + pts[3])
    ax.plot(*([hips_mid[i], pts[6][i]] for i in range(3)), "-", color="k", lw=3)
    ax.scatter(masses[:, 0], masses[:, 1], masses[:, 2], s=12, color="k")
    grid = np.linspace(-0.4, 0.4, 5)
    for g in grid:  # a few ground lines that move past as the robot walks
        ax.plot(centre[0] + np.array([-0.4, 0.4]), [centre[1] + g] * 2, [0.0, 0.0], color="0.8", lw=0.6)
        ax.plot([centre[0] + g] * 2, centre[1] + np.array([-0.4, 0.4]), [0.0, 0.0], color="0.8", lw=0.6)
    ax.set_xlim(centre[0] - 0.4, centre[0] + 0.4)
    ax.set_ylim(centre[1] - 0.4, centre[1] + 0.4)
    ax.set_zlim(0.0, 0.65)
    ax.set_box_aspect((1.0, 1.0, 0.8))
    ax.view_init(elev=18, azim=-120)
    ax.tick_params(labelsize=5)


def render_frame(model: BipedModel, pose: Pose, size: tuple[int, int] = (900, 300), views: Sequence[str] = VIEWS,
                 title: str | None = None) -> NDArray[np.uint8]:
    """(H, W, 3) uint8: the pose in each of ``views`` (side, front, oblique), world frame."""
    unknown = [v for v in views if v not in VIEWS]
    if unknown or not views:
        raise ValueError(f"views must be some of {VIEWS}, found {list(views)}")
    pts = model.skeleton(pose.q, pose.stance) + pose.origin
    masses = model.mass_positions(pose.q, pose.stance) + pose.origin
    centre = 0.5 * (pts[2] + pts[3])  # the camera follows the hips
    fig, canvas = _figure(size)
    for k, view in enumerate(views):
        if view == "oblique":
            ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
            _draw_oblique(ax, pts, masses, centre)
        else:
            ax = fig.add_subplot(1, len(views), k + 1)
            axis = 0 if view == "side" else 1
            _draw_planar(ax, pts, masses, axis, centre[axis])
        ax.set_title(f"{view} ({pose.stance.name.lower()} support)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_animation(frames: Sequence[NDArray], path: str | pathlib.Path, fps: float) -> pathlib.Path:
    """Write frames (H, W, 3) uint8 as a GIF (Pillow) or, where ffmpeg is installed, an MP4."""
    path = pathlib.Path(path)
    if not frames:
        raise ValueError("no frames to write")
    if path.suffix.lower() == ".gif":
        from PIL import Image

        # A 32-colour palette per frame: the figures are line drawings, and it keeps the file small.
        images = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE, colors=32) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0,
                       optimize=True)
        return path
    if path.suffix.lower() == ".mp4":
        from matplotlib import animation

        if not animation.writers.is_available("ffmpeg"):
            raise ValueError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")
        fig, _ = _figure((frames[0].shape[1], frames[0].shape[0]))
        ax = fig.add_axes((0, 0, 1, 1))
        ax.axis("off")
        image = ax.imshow(frames[0])
        writer = animation.FFMpegWriter(fps=round(fps))
        with writer.saving(fig, str(path), dpi=100):
            for f in frames:
                image.set_data(f)
                writer.grab_frame()
        return path
    raise ValueError(f"the animation file must end in .gif or .mp4, found {path.name!r}")
