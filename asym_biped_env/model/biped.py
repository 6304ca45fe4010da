"""The asymmetric 3-D biped in single support, and its impact map (paper Sect. 2).

Coordinates ``q = [q1, ..., q8]`` (paper Sect. 2.1): q1, q2 are the stance-shin pitch and
roll (unactuated), q3 the stance knee, (q4, q5) the stance hip pitch and roll, (q6, q7) the
swing hip roll and pitch, q8 the swing knee. The stance foot is at the origin and the stance
heading q0 is dropped (it is fixed in single support). Frames and signs are documented in
``kinematics.py``; the robot walks toward -x.

Every method is batch-first: ``q`` of shape (8,) or (..., 8). ``stance`` is a
:class:`Stance` (or 1 / 2), or an integer array of the batch shape for mixed phases.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.model.kinematics import (FOOT, N_POINTS, Single, batch, dynamics_batch,
                                             mass_matrix_and_bias)
from asym_biped_env.params import BipedParams

__all__ = ["Stance", "ImpactResult", "BipedModel", "N_Q", "N_U"]

N_Q = 8  # generalised coordinates in single support
N_U = 6  # actuated joints q3..q8
_EZ = np.array([0.0, 0.0, 1.0])


class Stance(enum.IntEnum):
    """The support leg, the paper's v: 1 is left support, 2 is right support."""

    LEFT = 1
    RIGHT = 2

    @property
    def other(self) -> Stance:
        return Stance.RIGHT if self is Stance.LEFT else Stance.LEFT


class ImpactResult(NamedTuple):
    """Result of :meth:`BipedModel.impact` (Eq. 5 and the relabeling of Sect. 2.2)."""

    q_plus: NDArray[np.float64]  # (..., 8) relabeled configuration, new stance leg
    dq_plus: NDArray[np.float64]  # (..., 8) relabeled velocities just after impact
    impulse: NDArray[np.float64]  # (..., 4) N s: force on the striking foot (x, y, z), then yaw moment (N m s)
    stance_plus: Stance | NDArray[np.int64]  # the new stance leg
    trailing_foot_velocity: NDArray[np.float64]  # (..., 3) m/s, old stance foot just after impact
    heading: NDArray[np.float64]  # (...,) rad, heading of the new stance shin, dropped by the relabeling
    dq_extended_plus: NDArray[np.float64]  # (..., 12) [x, y, z, q0, q1..q8] rates after impact, old labels


@dataclass(frozen=True)
class _PhaseGeometry:
    lengths: tuple | None  # l_st_shin, l_st_thigh, w, l_torso, l_sw_thigh, l_sw_shin (None if mixed)
    masses: NDArray[np.float64]  # (5,) or (N, 5): stance shin, stance thigh, torso, swing thigh, swing shin
    stance: Stance | NDArray[np.int64] = Stance.LEFT  # one phase, or the flat (N,) stance array
    kin: dict | None = None  # kinematics function name -> Single (one robot; .K: batch constants)


_KIN_FUNCTIONS = ("mass_rows", "mass_jac_rows", "points_jacobians", "dynamics_terms", "skeleton")
_SHIN = Single("shin")


class BipedModel:
    """Stateless dynamics of the biped: ``D(q) ddq + H(q, dq) = B u`` (Eq. 3)."""

    def __init__(self, params: BipedParams | None = None):
        if params is None:
            params = BipedParams()
        if not isinstance(params, BipedParams):
            raise TypeError(f"params must be a BipedParams, found {type(params).__name__}")
        self.params = params
        p = params

        def geometry(stance, lengths, masses):
            kin = {name: Single(name, lengths, masses, p.g) for name in _KIN_FUNCTIONS}
            masses = np.array(masses)
            masses.setflags(write=False)
            return _PhaseGeometry(lengths, masses, stance, kin)

        self._geometry = {
            Stance.LEFT: geometry(Stance.LEFT, (p.L1, p.L2, p.W, p.L3, p.L4, p.L5),
                                  [p.m1, p.m2, p.m3, p.m4, p.m5]),
            Stance.RIGHT: geometry(Stance.RIGHT, (p.L5, p.L4, -p.W, p.L3, p.L2, p.L1),
                                   [p.m5, p.m4, p.m3, p.m2, p.m1]),
        }
        B = np.zeros((N_Q, N_U))
        B[2:, :] = np.eye(N_U)
        B.setflags(write=False)
        self._B = B

    def __repr__(self) -> str:
        return f"BipedModel({self.params!r})"

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def _as_state(x: ArrayLike, name: str, size: int = N_Q) -> NDArray[np.float64]:
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != size:
            raise ValueError(f"{name} must have shape ({size},) or (..., {size}); found {arr.shape}")
        return arr

    def _phase(self, stance, batch_shape: tuple) -> _PhaseGeometry:
        if type(stance) is Stance:
            return self._geometry[stance]
        s = np.asarray(stance)
        if s.ndim == 0:
            try:
                return self._geometry[Stance(int(s))]
            except ValueError:
                raise ValueError(f"stance must be Stance.LEFT (1) or Stance.RIGHT (2), found {stance!r}") from None
        if s.shape != batch_shape:
            raise ValueError(f"stance array must have the batch shape {batch_shape}, found {s.shape}")
        if not np.all((s == 1) | (s == 2)):
            raise ValueError(f"stance values must be 1 (left) or 2 (right), found {np.unique(s)}")
        flat = s.reshape(-1).astype(np.int64)
        if flat.size == 1:  # one robot: the single-phase geometry (see _flatten)
            return self._geometry[Stance(int(flat[0]))]
        left, right = self._geometry[Stance.LEFT], self._geometry[Stance.RIGHT]
        masses = np.where((flat == 1)[:, None], left.masses, right.masses)
        return _PhaseGeometry(None, masses, flat)

    def _by_stance(self, geom, fn, *arrays):
        """``fn(phase_geometry, *arrays)`` for a batch, split by stance when mixed.

        ``arrays`` have the flat batch as leading axis; ``fn`` returns a tuple of arrays
        with that leading axis (or None entries), which are reassembled in batch order.
        """
        if geom.lengths is not None:
            return fn(geom, *arrays)
        stance = geom.stance
        if stance.size == 0:
            return fn(self._geometry[Stance.LEFT], *arrays)
        out = None
        for st in (Stance.LEFT, Stance.RIGHT):
            idx = np.flatnonzero(stance == st)
            if idx.size == 0:
                continue
            res = fn(self._geometry[st], *(a[idx] for a in arrays))
            if out is None:
                out = tuple(None if r is None else np.empty((stance.size, *r.shape[1:])) for r in res)
            for o, r in zip(out, res):
                if o is not None:
                    o[idx] = r
        return out

    @staticmethod
    def _columns(x: NDArray[np.float64]) -> list:
        """Split (8,) into floats or (N, 8) into 8 arrays of shape (N,)."""
        if x.ndim == 1:
            return x.tolist()
        return list(np.ascontiguousarray(x.T))

    def _flatten(self, q, dq=None):
        q = self._as_state(q, "q")
        batch_shape = q.shape[:-1]
        if dq is not None:
            dq = self._as_state(dq, "dq")
            if dq.shape != q.shape:
                raise ValueError(f"dq must have the shape of q {q.shape}, found {dq.shape}")
            dq = dq.reshape(-1, N_Q) if batch_shape else dq
        qf = q.reshape(-1, N_Q) if batch_shape else q
        if batch_shape and qf.shape[0] == 1:  # one robot in a batch: the faster plain-float path
            qf = qf[0]
            dq = None if dq is None else dq[0]
        return qf, dq, batch_shape

    # ------------------------------------------------------------ kinematics
    # One robot (q of shape (8,)) runs the generated straight-line code on Python floats; a
    # batch runs the vectorised code it was recorded from (kinematics.batch), split by stance
    # when the phases are mixed. Both give bitwise the same numbers.
    def _points_jacobians(self, qf, geom):
        if qf.ndim == 1:
            flat = geom.kin["points_jacobians"](qf.tolist())
            return flat[: 3 * N_POINTS].reshape(N_POINTS, 3), flat[3 * N_POINTS:].reshape(N_POINTS, 3, N_Q)
        return self._by_stance(geom, lambda g, q: batch("points_jacobians", q, None, g.kin["points_jacobians"].K), qf)

    def _terms(self, qf, dqf, geom):
        """Points (.., 6, 3), Jacobians (.., 6, 3, 8), velocity-product accelerations (.., 6, 3)."""
        if qf.ndim == 1:
            flat = geom.kin["dynamics_terms"](qf.tolist(), dqf.tolist())
            n_pj = 3 * N_POINTS * (1 + N_Q)
            points = flat[: 3 * N_POINTS].reshape(N_POINTS, 3)
            jac = flat[3 * N_POINTS: n_pj].reshape(N_POINTS, 3, N_Q)
            return points, jac, flat[n_pj:].reshape(N_POINTS, 3)
        return self._by_stance(geom, lambda g, q, dq: batch("dynamics_terms", q, dq, g.kin["dynamics_terms"].K),
                               qf, dqf)

    @staticmethod
    def _gram(weighted, jac):
        """sum_p weighted_p^T jac_p over the 5 masses: (..., 5, 3, n) x2 -> (..., n, n)."""
        n = jac.shape[-1]
        a = weighted.reshape(*weighted.shape[:-3], 15, n)
        b = jac.reshape(*jac.shape[:-3], 15, n)
        return np.swapaxes(a, -1, -2) @ b

    @staticmethod
    def _unflatten(x, batch_shape, tail):
        return x.reshape(*batch_shape, *tail) if batch_shape else x

    def mass_positions(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 5, 3) m: stance shin, stance thigh, torso, swing thigh, swing shin."""
        qf, _, bs = self._flatten(q)
        points, _ = self._points_jacobians(qf, self._phase(stance, bs))
        return self._unflatten(points[..., :5, :], bs, (5, 3))

    def mass_jacobians(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 5, 3, 8): d(mass positions)/dq."""
        qf, _, bs = self._flatten(q)
        _, jac = self._points_jacobians(qf, self._phase(stance, bs))
        return self._unflatten(jac[..., :5, :, :], bs, (5, 3, N_Q))

    def swing_foot_position(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3) m, the swing foot relative to the stance foot."""
        qf, _, bs = self._flatten(q)
        points, _ = self._points_jacobians(qf, self._phase(stance, bs))
        return self._unflatten(points[..., FOOT, :], bs, (3,))

    def swing_foot_jacobian(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3, 8): d(swing foot position)/dq."""
        qf, _, bs = self._flatten(q)
        _, jac = self._points_jacobians(qf, self._phase(stance, bs))
        return self._unflatten(jac[..., FOOT, :, :], bs, (3, N_Q))

    def swing_foot_velocity(self, q: ArrayLike, dq: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3) m/s."""
        qf, dqf, bs = self._flatten(q, dq)
        _, jac = self._points_jacobians(qf, self._phase(stance, bs))
        return self._unflatten(np.einsum("...ij,...j->...i", jac[..., FOOT, :, :], dqf), bs, (3,))

    def swing_foot_acceleration_bias(self, q: ArrayLike, dq: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3) m/s^2: (d/dt J_foot) dq, so that foot acceleration = J_foot ddq + this."""
        qf, dqf, bs = self._flatten(q, dq)
        _, _, bias = self._terms(qf, dqf, self._phase(stance, bs))
        return self._unflatten(bias[..., FOOT, :], bs, (3,))

    def com_position(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3) m, centre of mass relative to the stance foot."""
        qf, _, bs = self._flatten(q)
        geom = self._phase(stance, bs)
        points, _ = self._points_jacobians(qf, geom)
        com = np.einsum("...i,...ij->...j", geom.masses, points[..., :5, :]) / self.params.total_mass
        return self._unflatten(com, bs, (3,))

    def com_jacobian(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 3, 8): d(centre of mass)/dq."""
        qf, _, bs = self._flatten(q)
        geom = self._phase(stance, bs)
        _, jac = self._points_jacobians(qf, geom)
        jc = np.einsum("...i,...ijk->...jk", geom.masses, jac[..., :5, :, :]) / self.params.total_mass
        return self._unflatten(jc, bs, (3, N_Q))

    def skeleton(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 7, 3) m: stance foot, knee, hip, swing hip, swing knee, swing foot, torso end."""
        qf, _, bs = self._flatten(q)
        geom = self._phase(stance, bs)
        if qf.ndim == 1:
            pts = geom.kin["skeleton"](qf.tolist()).reshape(6, 3)
        else:
            pts, = self._by_stance(geom, lambda g, q: batch("skeleton", q, None, g.kin["skeleton"].K), qf)
        foot = np.zeros((*pts.shape[:-2], 1, 3))
        return self._unflatten(np.concatenate([foot, pts], axis=-2), bs, (7, 3))

    # --------------------------------------------------------------- dynamics
    @property
    def actuation_matrix(self) -> NDArray[np.float64]:
        """(8, 6) B of Eq. 2: the torques act on q3..q8."""
        return self._B

    def dynamics(self, q: ArrayLike, dq: ArrayLike, stance) -> tuple[NDArray, NDArray]:
        """``(D, H)`` of Eq. 3 from one kinematics evaluation: (..., 8, 8) and (..., 8).

        For point masses, ``D = sum_i m_i J_i^T J_i`` and ``H = sum_i m_i J_i^T (Jdot_i dq + g e_z)``.
        """
        qf, dqf, bs = self._flatten(q, dq)
        geom = self._phase(stance, bs)
        if qf.ndim == 1:
            rows = geom.kin["mass_rows"](qf.tolist(), dqf.tolist()).reshape(1, 15, N_Q + 1)
            D, H = mass_matrix_and_bias(rows)
            return D[0], H[0]
        D, H = self._by_stance(geom, lambda g, q, dq: dynamics_batch(q, dq, g.kin["mass_rows"].K), qf, dqf)
        return self._unflatten(D, bs, (N_Q, N_Q)), self._unflatten(H, bs, (N_Q,))

    def mass_matrix(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 8, 8) D(q) of Eq. 3, symmetric positive definite."""
        qf, _, bs = self._flatten(q)
        geom = self._phase(stance, bs)
        if qf.ndim == 1:
            rows = geom.kin["mass_jac_rows"](qf.tolist()).reshape(1, 15, N_Q + 1)
            return mass_matrix_and_bias(rows, want_h=False)[0][0]
        D, _ = self._by_stance(geom, lambda g, q: dynamics_batch(q, None, g.kin["mass_jac_rows"].K), qf)
        return self._unflatten(D, bs, (N_Q, N_Q))

    def bias_forces(self, q: ArrayLike, dq: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 8) H(q, dq) = C(q, dq) dq + G(q) of Eq. 3."""
        return self.dynamics(q, dq, stance)[1]

    def gravity_forces(self, q: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 8) G(q), the gravity part of H."""
        q = self._as_state(q, "q")
        return self.bias_forces(q, np.zeros_like(q), stance)

    def accelerations(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike, stance) -> NDArray[np.float64]:
        """(..., 8) ddq from Eq. 3 (a linear solve, never an inverse)."""
        D, H = self.dynamics(q, dq, stance)
        u = self._as_state(u, "u", N_U)
        rhs = np.einsum("ij,...j->...i", self._B, u) - H
        return np.linalg.solve(D, rhs[..., None])[..., 0]

    def energy(self, q: ArrayLike, dq: ArrayLike, stance) -> tuple[NDArray, NDArray]:
        """(kinetic, potential) in J, each of the batch shape. Potential is zero at foot height."""
        qf, dqf, bs = self._flatten(q, dq)
        geom = self._phase(stance, bs)
        points, jac = self._points_jacobians(qf, geom)
        vel = np.einsum("...pkj,...j->...pk", jac[..., :5, :, :], dqf)
        kinetic = 0.5 * np.einsum("...p,...pk,...pk->...", geom.masses, vel, vel)
        potential = self.params.g * np.einsum("...p,...p->...", geom.masses, points[..., :5, 2])
        return self._unflatten(kinetic, bs, ()), self._unflatten(potential, bs, ())

    def ground_reaction_force(self, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, stance) -> NDArray:
        """(..., 3) N, the force of the ground on the stance foot: ``sum_i m_i (a_i + g e_z)``."""
        qf, dqf, bs = self._flatten(q, dq)
        ddqf = self._as_state(ddq, "ddq").reshape(qf.shape)
        geom = self._phase(stance, bs)
        _, jac, bias = self._terms(qf, dqf, geom)
        acc = np.einsum("...pkj,...j->...pk", jac[..., :5, :, :], ddqf) + bias[..., :5, :]
        acc[..., 2] += self.params.g
        return self._unflatten(np.einsum("...p,...pk->...k", geom.masses, acc), bs, (3,))

    # ------------------------------------------------------- swing-shin angles
    def _shin(self, qf):
        if qf.ndim == 1:
            flat = _SHIN(qf.tolist())
            return flat[:9].reshape(3, 3), flat[9:].reshape(3, N_Q)
        rot, jac_w = batch("shin", qf, None, {})
        return rot, jac_w

    @staticmethod
    def _zyx_angles(rot):
        """R = Rz(psi) Ry(a) Rx(b) -> (psi, a, b)."""
        psi = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
        a = np.arctan2(-rot[..., 2, 0], np.hypot(rot[..., 2, 1], rot[..., 2, 2]))
        b = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
        return psi, a, b

    @staticmethod
    def _zyx_rates(psi, a, omega):
        """World angular velocity -> (dpsi, da, db) for R = Rz(psi) Ry(a) Rx(b)."""
        cpsi, spsi = np.cos(psi), np.sin(psi)
        wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
        db = (wx * cpsi + wy * spsi) / np.cos(a)
        da = -wx * spsi + wy * cpsi
        dpsi = wz + db * np.sin(a)
        return dpsi, da, db

    def relabel(self, q: ArrayLike, stance) -> tuple[NDArray, NDArray]:
        """Configuration relabeling of Sect. 2.2: returns ``(q_plus, heading)``.

        The new stance shin frame is the old swing shin frame ``R5 = Rz(psi) Ry(q1+) Rx(q2+)``;
        the heading ``psi`` is dropped, and the joints reverse: ``(q3..q8)+ = (q8..q3)-``.
        """
        qf, _, bs = self._flatten(q)
        self._phase(stance, bs)  # validates stance
        rot, _ = self._shin(qf)
        psi, a, b = self._zyx_angles(rot)
        q_plus = np.concatenate([np.stack([a, b], axis=-1), qf[..., :1:-1]], axis=-1)
        return self._unflatten(q_plus, bs, (N_Q,)), self._unflatten(psi, bs, ())

    # ----------------------------------------------------------------- impact
    def impact(self, q: ArrayLike, dq: ArrayLike, stance) -> ImpactResult:
        """Rigid impact of the swing foot (Eq. 5) followed by the relabeling (Eq. 6).

        Extended coordinates ``q_e = [x, y, z, q0, q1..q8]`` of the stance foot, its heading
        and the joints, evaluated at ``q0 = 0``. The striking foot's position and the swing
        shin heading ``psi`` are constrained: ``E = d[x_sw, y_sw, z_sw, psi_sw]/dq_e``.
        """
        qf, dqf, bs = self._flatten(q, dq)
        geom = self._phase(stance, bs)
        points, jac = self._points_jacobians(qf, geom)
        rot, jac_w = self._shin(qf)
        lead = qf.shape[:-1]
        n_e = N_Q + 4

        # Extended point Jacobians [I3 | e_z x p | J]: base translation, heading, joints.
        jac_e = np.zeros((*lead, N_POINTS, 3, n_e))
        jac_e[..., 0, 0] = jac_e[..., 1, 1] = jac_e[..., 2, 2] = 1.0
        jac_e[..., 0, 3] = -points[..., 1]
        jac_e[..., 1, 3] = points[..., 0]
        jac_e[..., 4:] = jac
        jm = jac_e[..., :5, :, :]
        D_e = self._gram(geom.masses[..., :, None, None] * jm, jm)

        # Heading rate of the swing shin: dpsi = w_z + tan(a) (w_x cos psi + w_y sin psi).
        psi, a, b = self._zyx_angles(rot)
        ta = np.tan(a)[..., None]
        dpsi_dq = jac_w[..., 2, :] + ta * (np.cos(psi)[..., None] * jac_w[..., 0, :]
                                           + np.sin(psi)[..., None] * jac_w[..., 1, :])
        E = np.zeros((*lead, 4, n_e))
        E[..., :3, :] = jac_e[..., FOOT, :, :]
        E[..., 3, 3] = 1.0
        E[..., 3, 4:] = dpsi_dq

        # Eq. (5): [D_e, -E^T; E, 0] [dq_e+; F] = [D_e dq_e-; 0]
        dq_e_minus = np.zeros((*lead, n_e))
        dq_e_minus[..., 4:] = dqf
        kkt = np.zeros((*lead, n_e + 4, n_e + 4))
        kkt[..., :n_e, :n_e] = D_e
        kkt[..., :n_e, n_e:] = -np.swapaxes(E, -1, -2)
        kkt[..., n_e:, :n_e] = E
        rhs = np.zeros((*lead, n_e + 4))
        rhs[..., :n_e] = np.einsum("...ij,...j->...i", D_e, dq_e_minus)
        sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
        dq_e_plus, impulse = sol[..., :n_e], sol[..., n_e:]

        # Relabeling: new (q1, q2) are the swing shin's pitch and roll; joints reverse.
        omega = np.einsum("...ij,...j->...i", jac_w, dq_e_plus[..., 4:])
        omega[..., 2] += dq_e_plus[..., 3]
        _, da, db = self._zyx_rates(psi, a, omega)
        q_plus = np.concatenate([np.stack([a, b], axis=-1), qf[..., :1:-1]], axis=-1)
        dq_plus = np.concatenate([np.stack([da, db], axis=-1), dq_e_plus[..., :5:-1]], axis=-1)

        s = np.asarray(stance)
        stance_plus = Stance(int(s)).other if s.ndim == 0 else np.where(s == 1, 2, 1)
        return ImpactResult(
            q_plus=self._unflatten(q_plus, bs, (N_Q,)),
            dq_plus=self._unflatten(dq_plus, bs, (N_Q,)),
            impulse=self._unflatten(impulse, bs, (4,)),
            stance_plus=stance_plus,
            trailing_foot_velocity=self._unflatten(dq_e_plus[..., :3], bs, (3,)),
            heading=self._unflatten(psi, bs, ()),
            dq_extended_plus=self._unflatten(dq_e_plus, bs, (n_e,)),
        )
