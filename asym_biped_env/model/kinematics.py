"""Kinematics and dynamics terms of the biped, for one robot or for arrays of robots.

The chain table below (``JOINTS``, ``LINKS``, ``POINTS``) is the single source of truth for
the robot's geometry. One algorithm (:class:`_Chain`) evaluates it; it runs in two ways:

* **the compiled code** (the runtime path, for one robot and for batches): ``_generate.py``
  records the methods of :class:`_Chain` by running them with n = 1 on numpy object arrays of
  tracer variables, and writes them to ``_generated.py`` as straight-line scalar code, one
  numba kernel per function (``mass_rows(q, dq, k, out)`` and so on, see :data:`SHAPES`).
  ``kernels.py`` calls them once per robot in its batch kernels, so a robot gives
  bitwise the same results alone and inside any batch, in any phase mix.
* **the numpy batch code** (:func:`batch`, :func:`dynamics_batch`): the methods of
  :class:`_Chain` on float arrays, component-major (arrays of shape (..., n), robots last), in
  chunks of :data:`CHUNK` robots with per-thread cached buffers. It is the source the compiled
  code is traced from (:func:`fingerprint` ties the two), and the fallback when
  ``_generated.py`` is out of date (:data:`GENERATED` is then None, with a warning). The
  traced code performs the same IEEE operations in the same order, so both agree to rounding
  (bitwise where ``np.sin``/``np.cos`` agree with libm's ``sin``/``cos``).

Frames follow ``docs/conventions.md`` ("Geometry and frames"; stance foot at the origin,
heading q0 = 0, z up)::

    R1 = Ry(q1) Rx(q2)                 stance shin,  knee  = foot + l_st_shin R1 e_z
    R2 = R1 Ry(q3)                     stance thigh, hip   = knee + l_st_thigh R2 e_z
    R3 = R2 Ry(q4) Rx(q5)              pelvis/torso, hip_sw = hip + w R3 e_y,
                                       torso mass = (hip + hip_sw)/2 + (l_torso/2) R3 e_z
    R4 = R3 Rx(-q6) Ry(-q7)            swing thigh,  knee_sw = hip_sw - l_sw_thigh R4 e_z
    R5 = R4 Ry(-q8)                    swing shin,   foot_sw = knee_sw - l_sw_shin R5 e_z

``w = +W`` in left support and ``-W`` in right support. Point masses sit at link midpoints.

Kinematics of the serial chain, frames ``F_j = F_{j-1} Rot_k(sign_j q_j)``:

* world joint axis:               ``a_j = sign_j F_{j-1} e_k``;
* link vector l, fixed in frame F: ``u_l = scale_l L_l F e_axis``; a point is ``sum_l C_pl u_l``;
* Jacobian column of a point:     ``dp/dq_j = a_j x sum_{l: frame(l) >= j} C_pl u_l``
  (the chain rule: ``dF/dq_j = [a_j]x F`` for every frame F at or after joint j);
* frame angular velocity:         ``W_j = W_{j-1} + a_j dq_j``;
* velocity-product angular accel: ``alpha_j = alpha_{j-1} + (W_{j-1} x a_j) dq_j``;
* velocity-product acceleration of a link vector in frame (W, alpha):
  ``alpha x u + W x (W x u)``; a point's is ``sum_l C_pl`` of those.
"""

from __future__ import annotations

import hashlib
import math
import pathlib
import threading
import warnings
from collections.abc import Mapping, Sequence
from types import ModuleType
from typing import Any, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["N_POINTS", "FOOT", "CHUNK", "CHAIN", "SHAPES", "GENERATED", "Single", "batch",
           "dynamics_batch", "mass_matrix_and_bias", "constants", "constant_array"]

# The algorithm's arrays: float64 in the batch code, object arrays of tracer variables while
# ``_generate.py`` records it.
Values: TypeAlias = NDArray[np.float64] | NDArray[np.object_]
Constants: TypeAlias = Mapping[str, Values]  # of one function and phase (see :func:`constants`)
_Step: TypeAlias = tuple[int, int, int, bool, int]  # of a frame plan: joint, x slot, y slot, plus, out slot
_Index: TypeAlias = tuple[NDArray[np.int_], NDArray[np.int_]]  # (components, slots) into the frame columns
_Plan: TypeAlias = tuple[tuple[_Step, ...], int, _Index, _Index, NDArray[np.int_]]  # steps, slots, axes, links, final

# ------------------------------------------------------------------------------ chain table
# Joint j = 1..8 turns the previous frame about its own axis (0 = x, 1 = y, 2 = z) by sign*q_j.
JOINTS = (
    (1, +1.0),  # q1 stance shin pitch      R1 = Ry(q1) Rx(q2)
    (0, +1.0),  # q2 stance shin roll
    (1, +1.0),  # q3 stance knee            R2 = R1 Ry(q3)
    (1, +1.0),  # q4 stance hip pitch       R3 = R2 Ry(q4) Rx(q5)
    (0, +1.0),  # q5 stance hip roll
    (0, -1.0),  # q6 swing hip roll         R4 = R3 Rx(-q6) Ry(-q7)
    (1, -1.0),  # q7 swing hip pitch
    (1, -1.0),  # q8 swing knee             R5 = R4 Ry(-q8)
)
LENGTHS = ("l_st_shin", "l_st_thigh", "w", "l_torso", "l_sw_thigh", "l_sw_shin")
# Link vectors u = scale * LENGTHS[length] * F_frame e_axis  (frame j = after joint j).
LINKS = (
    # name          frame axis length scale
    ("shin_st",     2,    2,   0,     1.0),
    ("thigh_st",    3,    2,   1,     1.0),
    ("hip",         5,    1,   2,     1.0),
    ("torso_half",  5,    2,   3,     0.5),
    ("thigh_sw",    7,    2,   4,     -1.0),
    ("shin_sw",     8,    2,   5,     -1.0),
)
# Points as sums of the link vectors above (coefficients in LINKS order).
POINTS = {
    "m_shin_st":  (0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
    "m_thigh_st": (1.0, 0.5, 0.0, 0.0, 0.0, 0.0),
    "m_torso":    (1.0, 1.0, 0.5, 1.0, 0.0, 0.0),
    "m_thigh_sw": (1.0, 1.0, 1.0, 0.0, 0.5, 0.0),
    "m_shin_sw":  (1.0, 1.0, 1.0, 0.0, 1.0, 0.5),
    "foot_sw":    (1.0, 1.0, 1.0, 0.0, 1.0, 1.0),
    "knee_st":    (1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "hip_st":     (1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
    "hip_sw":     (1.0, 1.0, 1.0, 0.0, 0.0, 0.0),
    "knee_sw":    (1.0, 1.0, 1.0, 0.0, 1.0, 0.0),
    "torso_end":  (1.0, 1.0, 0.5, 2.0, 0.0, 0.0),
}
MASSES = ("m_shin_st", "m_thigh_st", "m_torso", "m_thigh_sw", "m_shin_sw")  # stance shin .. swing shin
KIN_POINTS = (*MASSES, "foot_sw")  # points_jacobians / dynamics_terms
SKELETON = ("knee_st", "hip_st", "hip_sw", "knee_sw", "foot_sw", "torso_end")
CHAIN = {"joints": JOINTS, "lengths": LENGTHS, "links": LINKS, "points": POINTS,
         "masses": MASSES, "kin_points": KIN_POINTS, "skeleton": SKELETON}

N_Q = len(JOINTS)
N_POINTS = len(KIN_POINTS)  # five point masses, then the swing foot
FOOT = KIN_POINTS.index("foot_sw")  # index of the swing foot among the points
N_MASS_ROWS = 3 * len(MASSES)
CHUNK = 256  # robots per chunk in the batch path (keeps the temporaries in cache)

# Outputs of the evaluated functions, row-major and concatenated in this order.
SHAPES: dict[str, tuple[tuple[int, ...], ...]] = {
    "mass_rows": ((N_MASS_ROWS, N_Q + 1),),
    "mass_jac_rows": ((N_MASS_ROWS, N_Q + 1),),
    "points_jacobians": ((N_POINTS, 3), (N_POINTS, 3, N_Q)),
    "dynamics_terms": ((N_POINTS, 3), (N_POINTS, 3, N_Q), (N_POINTS, 3)),
    "shin": ((3, 3), (3, N_Q)),
    "skeleton": ((len(SKELETON), 3),),
}

_W5 = np.array([0, 1, 2, 0, 1])  # components x y z x y: cross(a, b) = a[1:4] b[2:5] - a[2:5] b[1:4]


# ================================================================================ the algorithm
class _Arena:
    """Buffers of one chunk: cached float arrays (batch) or fresh object arrays (tracing)."""

    def __init__(self, n: int, trace: bool = False) -> None:
        self.n, self.trace = n, trace
        self.bufs: dict[str, Values] = {}

    def __call__(self, name: str, shape: tuple[int, ...], fill: float | None = None) -> Values:
        buf = self.bufs.get(name)
        if buf is None or buf.shape != shape:
            if self.trace:
                buf = np.full(shape, 0.0 if fill is None else float(fill), dtype=object)
            else:
                buf = np.empty(shape) if fill is None else np.full(shape, float(fill))
            self.bufs[name] = buf
        return buf


def _frame_plan(required: set[tuple[int, int]]) -> tuple[tuple[_Step, ...], int, dict[tuple[int, int], int]]:
    """Rotation chain F_j = F_{j-1} Rot_k(sign q_j), column by column, only what is needed.

    ``required`` holds (frame, column) pairs. Frame columns live in the slots of one array;
    the three identity columns are the last three slots. A step (j, x, y, plus, out) computes
    ``out = cos q_j * X +/- sign_j sin q_j * Y``. Returns (steps, n_slots, slot_of).
    """
    live: list[set[int]] = [set() for _ in range(N_Q + 1)]
    for f, k in required:
        live[f].add(k)
    for j in range(N_Q, 0, -1):
        k = JOINTS[j - 1][0]
        a, b = (k + 1) % 3, (k + 2) % 3
        live[j - 1].add(k)  # the joint axis
        if a in live[j] or b in live[j]:
            live[j - 1] |= {a, b}
    steps, slot_of, n = [], {}, 0
    cur = {k: ("I", k) for k in range(3)}
    for k in range(3):
        slot_of[(0, k)] = cur[k]
    for j in range(1, N_Q + 1):
        k = JOINTS[j - 1][0]
        a, b = (k + 1) % 3, (k + 2) % 3
        ra, rb = cur[a], cur[b]
        if a in live[j]:  # new_a = c A + sign s B
            steps.append((j - 1, ra, rb, True, n))
            cur[a] = ("S", n)
            n += 1
        if b in live[j]:  # new_b = c B - sign s A
            steps.append((j - 1, rb, ra, False, n))
            cur[b] = ("S", n)
            n += 1
        for col in range(3):
            if col in live[j] or col == k:
                slot_of[(j, col)] = cur[col]

    def slot(ref: tuple[str, int]) -> int:
        return ref[1] if ref[0] == "S" else n + ref[1]

    planned = tuple((j, slot(x), slot(y), plus, out) for j, x, y, plus, out in steps)
    return planned, n, {key: slot(ref) for key, ref in slot_of.items()}


class _PointSet:
    """Index tables of a set of points: (point, joint) pairs with a non-zero Jacobian column,
    stored joint-major, and their places in the dense outputs."""

    def __init__(self, names: tuple[str, ...], frame: NDArray[np.int_], jacobians: bool = True) -> None:
        self.names = names
        coef = np.array([POINTS[n] for n in names])
        self.coef = coef
        P = len(names)
        self.links = tuple(link for link in range(len(frame)) if np.any(coef[:, link]))
        if not jacobians:
            return
        moves = frame[None, :] >= np.arange(1, N_Q + 1)[:, None]  # (joint, link)
        moved = np.array([[np.any(coef[p] * moves[j]) for j in range(N_Q)] for p in range(P)])
        first = []
        for j in range(N_Q):
            p0 = int(np.argmax(moved[:, j])) if moved[:, j].any() else P
            if not (moved[p0:, j].all() and not moved[:p0, j].any()):
                raise ValueError(f"points {names} must be ordered by how far along the chain they sit")
            first.append(p0)
        self.first = first  # joint j moves the points first[j]:
        self.offset = np.cumsum([0] + [P - p0 for p0 in first])  # joint-major pair offsets
        self.n_pair = int(self.offset[-1])
        self.pair_joint = np.repeat(np.arange(N_Q), [P - p0 for p0 in first])
        self.pair_point = np.concatenate([np.arange(p0, P) for p0 in first]).astype(int)
        self.level_links = tuple(tuple(link for link in range(len(frame))
                                       if frame[link] == j + 1 and np.any(coef[:, link]))
                                 for j in range(N_Q))
        # Joints that move the same links (from link l0 on) and the same points (from p0 on)
        # share their lever vectors: groups (l0, p0, j0, j1, pair offset).
        groups: list[list[int]] = []
        for j in range(N_Q):
            if first[j] == P:
                continue
            l0 = min(link for link in range(len(frame)) if moves[j, link])
            if groups and groups[-1][:2] == [l0, first[j]] and groups[-1][3] == j:
                groups[-1][3] = j + 1
            else:
                groups.append([l0, first[j], j, j + 1, int(self.offset[j])])
        self.groups = tuple(tuple(g) for g in groups)
        pp, pj = self.pair_point, self.pair_joint
        self.jac_dest = np.concatenate([(pp * 3 + k) * N_Q + pj for k in range(3)])  # in (n, P, 3, nj)
        self.row_dest = np.concatenate([(k * P + pp) * (N_Q + 1) + pj for k in range(3)])  # in (n, 3P, nj+1)
        self.row_fdest = np.array([(k * P + p) * (N_Q + 1) + N_Q for k in range(3) for p in range(P)])


class _Chain:
    """The vectorised evaluator of the chain table (see the module docstring)."""

    def __init__(self) -> None:
        self.sign = np.array([s for _, s in JOINTS])
        self.frame = np.array([f for _, f, _, _, _ in LINKS])
        if self.frame.min() < 1:
            raise ValueError("every link must be fixed in a frame after the first joint")
        self.link_len = np.array([i for _, _, _, i, _ in LINKS])
        self.link_scale = np.array([sc for *_, sc in LINKS])
        axes = {(j, JOINTS[j][0]) for j in range(N_Q)}
        links = {(f, k) for _, f, k, _, _ in LINKS}
        self.plans: dict[str, _Plan] = {}
        for name, req in (("links", axes | links), ("final", axes | links | {(N_Q, k) for k in range(3)})):
            steps, n_slot, slot_of = _frame_plan(req)
            ax = np.array([slot_of[(j, JOINTS[j][0])] for j in range(N_Q)])
            li = np.array([slot_of[(f, k)] for _, f, k, _, _ in LINKS])
            final = np.array([slot_of.get((N_Q, k), -1) for k in range(3)])
            self.plans[name] = (steps, n_slot, (_W5[:, None], ax[None, :]), (_W5[:, None], li[None, :]), final)
        self.link_w = self.frame - 1  # the angular velocity of link l's frame is W[:, frame - 1]
        self.ix_af = (_W5[:, None], (self.frame - 1)[None, :])
        self.sets = {MASSES: _PointSet(MASSES, self.frame), KIN_POINTS: _PointSet(KIN_POINTS, self.frame),
                     SKELETON: _PointSet(SKELETON, self.frame, jacobians=False)}

    # -------------------------------------------------------------------- constants
    def constants(self, names: tuple[str, ...], lengths: Sequence[float], masses: Sequence[float] | None = None,
                  g: float = 0.0) -> dict[str, NDArray[np.float64]]:
        """Per-phase constants: ``C`` (P, links) = coefficients x link lengths (x sqrt(mass)),
        and with masses ``gz`` (P, 1) = sqrt(mass) g."""
        ls = np.asarray(lengths, dtype=float)[self.link_len] * self.link_scale
        coef = self.sets[names].coef
        if masses is None:
            return {"C": coef * ls}
        w = np.sqrt(np.asarray(masses, dtype=float))
        return {"C": coef * ls * w[:, None], "gz": (w * g)[:, None]}

    # ------------------------------------------------------------------- the steps
    def _axes_links(self, ws: _Arena, q: Values, plan_name: str) -> tuple[Values, Values, Values, _Plan]:
        """Signed world joint axes A (5, nj, n) and unit link directions U (5, nl, n)."""
        n = ws.n
        steps, n_slot, ix_a, ix_u, _ = plan = self.plans[plan_name]
        qT = ws("qT", (N_Q, n))
        qT[...] = q.T
        c, s = ws("c", (N_Q, n)), ws("s", (N_Q, n))
        np.cos(qT, out=c)
        np.sin(qT, out=s)
        c3, s3 = ws("c3", (N_Q, 3, n)), ws("s3", (N_Q, 3, n))
        c3[...] = c[:, None, :]
        np.multiply(s[:, None, :], self.sign[:, None, None], out=s3)
        FR = ws("FR" + plan_name, (n_slot + 3, 3, n))
        FR[n_slot:] = np.eye(3)[:, :, None] if not ws.trace else np.eye(3).astype(object)[:, :, None]
        t1, t2 = ws("t1", (3, n)), ws("t2", (3, n))
        mul = np.multiply
        for j, x, y, plus, out in steps:
            mul(FR[x], c3[j], out=t1)
            mul(FR[y], s3[j], out=t2)
            (np.add if plus else np.subtract)(t1, t2, out=FR[out])
        FRT = FR.transpose(1, 0, 2)
        A, U = ws("A", (5, N_Q, n)), ws("U", (5, len(LINKS), n))
        A[...] = FRT[ix_a]
        A *= self.sign[:, None]
        U[...] = FRT[ix_u]
        return A, U, FR, plan

    def _jacobian_pairs(self, ws: _Arena, ps: _PointSet, A: Values, U: Values, C: Values) -> Values:
        """Columns a_j x r_pj of the (point, joint) pairs, (3, n_pair, n), joint-major, where
        r_pj = sum of the point's link vectors from the first link joint j turns on."""
        n, nl, P = ws.n, len(LINKS), len(ps.names)
        mul = np.multiply
        X = ws("X", (5, nl, P, n))  # X[:, l, p] = C[p, l] u_l, then its sums over links l.. (tip first)
        mul(U[:, :, None, :], C.T[None, :, :, None], out=X)
        for link in range(nl - 2, -1, -1):
            X[:, link] += X[:, link + 1]
        J, Jt = ws("J", (3, ps.n_pair, n)), ws("Jt", (3, ps.n_pair, n))
        for l0, p0, j0, j1, off in ps.groups:
            m = (j1 - j0) * (P - p0)
            Jg = J[:, off:off + m].reshape(3, j1 - j0, P - p0, n)
            Tg = Jt[:, off:off + m].reshape(3, j1 - j0, P - p0, n)
            a, r = A[:, j0:j1, None, :], X[:, l0, None, p0:, :]
            mul(a[1:4], r[2:5], out=Jg)
            mul(a[2:5], r[1:4], out=Tg)
            Jg -= Tg
        return J

    def _combine(self, ws: _Arena, name: str, ps: _PointSet, C: Values, V: Values) -> Values:
        """sum_l C[:, l] V[:, l] over the links, in order: (3, P, n) from V (3+, nl, n)."""
        n, P = ws.n, len(ps.names)
        X = ws(name + "x", (3, len(LINKS), P, n))
        np.multiply(V[0:3, :, None, :], C.T[None, :, :, None], out=X)
        out = ws(name, (3, P, n))
        out[...] = X[:, ps.links[0]]
        for link in ps.links[1:]:
            out += X[:, link]
        return out

    def _bias(self, ws: _Arena, ps: _PointSet, A: Values, U: Values, dq: Values, C: Values) -> Values:
        """Velocity-product accelerations (d/dt J) dq of the points, (3, P, n)."""
        n, nl = ws.n, len(LINKS)
        mul = np.multiply
        dqT = ws("dqT", (N_Q, n))
        dqT[...] = dq.T
        Ad, W = ws("Ad", (5, N_Q, n)), ws("W", (5, N_Q, n))
        mul(A, dqT, out=Ad)  # a_j dq_j
        W[:, 0] = Ad[:, 0]  # angular velocity after joint j
        for j in range(1, N_Q):
            np.add(W[:, j - 1], Ad[:, j], out=W[:, j])
        tm, tm2 = ws("tm", (3, N_Q - 1, n)), ws("tm2", (3, N_Q - 1, n))
        mul(W[1:4, :-1], Ad[2:5, 1:], out=tm)
        mul(W[2:5, :-1], Ad[1:4, 1:], out=tm2)
        tm -= tm2  # (W_{j-1} x a_j) dq_j
        Al = ws("Al", (3, N_Q, n), fill=0.0)  # angular acceleration after joint j (0 after joint 1)
        Al[:, 1] = tm[:, 0]
        for j in range(2, N_Q):
            np.add(Al[:, j - 1], tm[:, j - 1], out=Al[:, j])
        WF, AF = ws("WF", (5, nl, n)), ws("AF", (5, nl, n))
        np.take(W, self.link_w, axis=1, out=WF)
        AF[...] = Al[self.ix_af]
        V, Bl, Bt = ws("V", (5, nl, n)), ws("Bl", (3, nl, n)), ws("Bt", (3, nl, n))
        mul(WF[1:4], U[2:5], out=V[0:3])
        mul(WF[2:5], U[1:4], out=Bt)
        V[0:3] -= Bt  # W x u
        V[3:5] = V[0:2]
        mul(AF[1:4], U[2:5], out=Bl)
        mul(AF[2:5], U[1:4], out=Bt)
        Bl -= Bt  # alpha x u
        mul(WF[1:4], V[2:5], out=Bt)
        Bl += Bt
        mul(WF[2:5], V[1:4], out=Bt)
        Bl -= Bt  # + W x (W x u)
        return self._combine(ws, "f", ps, C, Bl)

    # --------------------------------------------------------------- the functions
    # Each writes its outputs for the chunk of robots q (n, 8) into `out` (arrays with the
    # robots first), and is traced, with n = 1, into the code for one robot.
    def mass_rows(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values],
                  bias: bool = True) -> None:
        """out[0] (n, 15, 9): rows (xyz, mass) of [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)];
        the last column stays zero without ``bias``. ``out[0]`` must hold zeros where J has
        structural zeros (its previous contents from this function are fine)."""
        ps = self.sets[MASSES]
        A, U, _, _ = self._axes_links(ws, q, "links")
        J = self._jacobian_pairs(ws, ps, A, U, K["C"])
        rows = out[0].reshape(ws.n, -1)
        rows[:, ps.row_dest] = J.reshape(-1, ws.n).T
        if bias:
            assert dq is not None, "the velocity-product terms need dq"
            f = self._bias(ws, ps, A, U, dq, K["C"])
            f[2] += K["gz"]
            rows[:, ps.row_fdest] = f.reshape(-1, ws.n).T

    def mass_jac_rows(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values]) -> None:
        """As ``mass_rows`` without the velocity-product accelerations (the mass matrix only)."""
        self.mass_rows(ws, q, dq, K, out, bias=False)

    def points_jacobians(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values],
                         bias: bool = False) -> None:
        """out: positions (n, P, 3), Jacobians (n, P, 3, 8) [, velocity-product accel (n, P, 3)]."""
        ps = self.sets[KIN_POINTS]
        A, U, _, _ = self._axes_links(ws, q, "links")
        out[0][...] = self._combine(ws, "pos", ps, K["C"], U).transpose(2, 1, 0)
        J = self._jacobian_pairs(ws, ps, A, U, K["C"])
        out[1].reshape(ws.n, -1)[:, ps.jac_dest] = J.reshape(-1, ws.n).T
        if bias:
            assert dq is not None, "the velocity-product terms need dq"
            out[2][...] = self._bias(ws, ps, A, U, dq, K["C"]).transpose(2, 1, 0)

    def dynamics_terms(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values]) -> None:
        self.points_jacobians(ws, q, dq, K, out, bias=True)

    def skeleton(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values]) -> None:
        """out[0] (n, 6, 3): knee, hip, swing hip, swing knee, swing foot, torso end."""
        _, U, _, _ = self._axes_links(ws, q, "links")
        out[0][...] = self._combine(ws, "pos", self.sets[SKELETON], K["C"], U).transpose(2, 1, 0)

    def shin(self, ws: _Arena, q: Values, dq: Values | None, K: Constants, out: list[Values]) -> None:
        """out: the swing-shin rotation R5 (n, 3, 3) and its angular-velocity Jacobian (n, 3, 8)."""
        A, _, FR, plan = self._axes_links(ws, q, "final")
        out[0][...] = FR[plan[4]].transpose(2, 1, 0)  # R[n, i, col] = FR[slot(col), i, n]
        out[1][...] = A[0:3].transpose(2, 0, 1)


CHAIN_EVAL = _Chain()

# What each function needs: (points of its constants or None, with dq, with masses)
FUNCTIONS = {
    "mass_rows": (MASSES, True, True),
    "mass_jac_rows": (MASSES, False, True),
    "points_jacobians": (KIN_POINTS, False, False),
    "dynamics_terms": (KIN_POINTS, True, False),
    "shin": (None, False, False),
    "skeleton": (SKELETON, False, False),
}


def constants(name: str, lengths: Sequence[float] | None, masses: Sequence[float] | None = None,
              g: float = 0.0) -> dict[str, NDArray[np.float64]]:
    points, _, with_masses = FUNCTIONS[name]
    if points is None:
        return {}
    assert lengths is not None, f"{name} needs the link lengths"
    return CHAIN_EVAL.constants(points, lengths, masses if with_masses else None, g)


def fingerprint() -> str:
    """Hash of this module's table and algorithm (the source from the chain table to the
    batch section): ``_generated.py`` must have been traced from them."""
    src = pathlib.Path(__file__).read_text()
    start, stop = src.index("-" + "- chain table"), src.index("=" + "= batches")
    return hashlib.sha256(src[start:stop].encode()).hexdigest()[:16]


# ==================================================================================== batches
_TLS = threading.local()


def _arena(name: str, n: int) -> _Arena:
    cache = getattr(_TLS, "arenas", None)
    if cache is None:
        cache = _TLS.arenas = {}
    ws = cache.get((name, n))
    if ws is None:
        if len(cache) >= 16:  # a few batch sizes per thread at most
            cache.clear()
        ws = cache[(name, n)] = _Arena(n)
    return ws


def batch(name: str, q: NDArray[np.float64], dq: NDArray[np.float64] | None, K: Constants) -> list[NDArray[np.float64]]:
    """Run function ``name`` of the evaluator on robots q, dq (N, 8), one phase; returns its
    outputs (``SHAPES[name]``, robots first)."""
    N = q.shape[0]
    outs = [np.zeros((N, *s)) for s in SHAPES[name]]
    fn = getattr(CHAIN_EVAL, name)
    for s0 in range(0, N, CHUNK):
        s1 = min(N, s0 + CHUNK)
        fn(_arena(name, s1 - s0), q[s0:s1], None if dq is None else dq[s0:s1], K, [o[s0:s1] for o in outs])
    return outs


def mass_matrix_and_bias(rows: NDArray[np.float64],
                         want_h: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """D (n, 8, 8) and H (n, 8) from the rows (n, 15, 9) of ``mass_rows``: one small matmul
    per robot, the same for one robot and for a batch."""
    mj = np.ascontiguousarray(rows[:, :, :N_Q])  # a second buffer: the same one on both sides of @ is slow
    dh = np.matmul(mj.transpose(0, 2, 1), rows)
    D = np.ascontiguousarray(dh[:, :, :N_Q])
    return (D, np.ascontiguousarray(dh[:, :, N_Q])) if want_h else (D, None)


def dynamics_batch(q: NDArray[np.float64], dq: NDArray[np.float64] | None,
                   K: Constants) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """D (N, 8, 8) and H (N, 8) (None without dq) for robots q, dq (N, 8), one phase."""
    N = q.shape[0]
    D = np.empty((N, N_Q, N_Q))
    H = np.empty((N, N_Q)) if dq is not None else None
    name = "mass_rows" if dq is not None else "mass_jac_rows"
    fn = getattr(CHAIN_EVAL, name)
    for s0 in range(0, N, CHUNK):
        s1 = min(N, s0 + CHUNK)
        ws = _arena(name, s1 - s0)
        # zeros persist between chunks; an arena that is not tracing holds floats
        rows = cast(NDArray[np.float64], ws("rows", (s1 - s0, N_MASS_ROWS, N_Q + 1), fill=0.0))
        fn(ws, q[s0:s1], None if dq is None else dq[s0:s1], K, [rows])
        d, h = mass_matrix_and_bias(rows, dq is not None)
        D[s0:s1] = d
        if H is not None and h is not None:  # both, or neither (no dq)
            H[s0:s1] = h
    return D, H


# =================================================================================== one robot
_SIZES = {name: sum(math.prod(s) for s in shapes) for name, shapes in SHAPES.items()}


def _load_generated() -> ModuleType | None:
    """The module ``_generated`` when it was traced from this file's algorithm, else None
    (with a warning: the model then runs the numpy batch code, slower, same numbers)."""
    try:
        from asym_biped_env.model import _generated
    except ImportError:  # pragma: no cover - only while regenerating
        return None
    if getattr(_generated, "FINGERPRINT", None) != fingerprint():
        warnings.warn("asym_biped_env/model/_generated.py is out of date; run "
                      "`python -m asym_biped_env.model._generate`. The model uses the numpy batch code.",
                      RuntimeWarning, stacklevel=2)
        return None
    return _generated


# The compiled one-robot functions (the module ``_generated``), or None when stale. Any: its users
# test ``kernels.AVAILABLE``, which a type checker cannot narrow this by.
GENERATED: Any = _load_generated()


def constant_tuple(K: Constants) -> tuple[float, ...]:
    """The non-zero constants in the order the generated code takes them."""
    return tuple(float(v) for k in sorted(K) for v in np.asarray(K[k]).flat if v != 0.0)


def constant_array(K: Constants) -> NDArray[np.float64]:
    """:func:`constant_tuple` as the float64 array ``k`` that the compiled functions take."""
    return np.array(constant_tuple(K), dtype=np.float64)


class Single:
    """Function ``name`` for one robot of one phase (lengths, masses, g fixed).

    Call it with q (and dq) of 8 floats (arrays or lists); returns the flat output
    (``SHAPES[name]`` row-major, concatenated) from the compiled generated function, or from
    the numpy batch code with n = 1 when ``_generated.py`` is stale.
    """

    __slots__ = ("name", "fn", "k", "K", "size", "with_dq", "with_k")

    def __init__(self, name: str, lengths: Sequence[float] | None = None, masses: Sequence[float] | None = None,
                 g: float = 0.0) -> None:
        self.name, self.size = name, _SIZES[name]
        points, self.with_dq, _ = FUNCTIONS[name]
        self.K = constants(name, lengths, masses, g)
        self.k = constant_array(self.K)
        self.with_k = points is not None
        self.fn = None if GENERATED is None else getattr(GENERATED, name)

    def __call__(self, q: ArrayLike, dq: ArrayLike | None = None) -> NDArray[np.float64]:
        q = np.array(q, dtype=np.float64, order="C")  # a writeable C copy: one compiled signature
        dq = None if dq is None else np.array(dq, dtype=np.float64, order="C")
        if self.fn is None:  # stale generated code: the batch code with n = 1 (slower, same results)
            outs = batch(self.name, q[None], None if dq is None else dq[None], self.K)
            return np.concatenate([o.reshape(-1) for o in outs])
        out = np.empty(self.size)
        args: tuple[NDArray[np.float64] | None, ...] = (q, dq) if self.with_dq else (q,)
        if self.with_k:
            args += (self.k,)
        self.fn(*args, out)
        return out
