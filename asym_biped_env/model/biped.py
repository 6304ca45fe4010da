"""The asymmetric 3-D biped in single support, and its impact map (paper Sect. 2).

Coordinates ``q = [q1, ..., q8]`` (paper Sect. 2.1): q1, q2 are the stance-shin pitch and
roll (unactuated), q3 the stance knee, (q4, q5) the stance hip pitch and roll, (q6, q7) the
swing hip roll and pitch, q8 the swing knee. The stance foot is at the origin and the stance
heading q0 is dropped (it is fixed in single support). Frames and signs are documented in
``kinematics.py``; the robot walks toward -x.

Every method is batch-first: ``q`` of shape (8,) or (..., 8). ``stance`` is a
:class:`Stance` (or 1 / 2), or an integer array of the batch shape for mixed phases.

The numbers come from compiled kernels (``kernels.py``): a batch, of one phase or mixed, is
one call of a batch kernel (spread over threads from 64 robots on), and one robot is a batch of
one (validation costs a few array checks). A robot's results are therefore bitwise the same
alone and in any batch. While ``_generated.py`` is out of date, the same methods run the numpy batch
code of ``kinematics.py`` instead (with a warning at import).
"""

from __future__ import annotations

from typing import NamedTuple, TypeAlias, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.coordinates import N_Q, N_U, Stance
from asym_biped_env.model import kernels
from asym_biped_env.model.kinematics import FOOT
from asym_biped_env.params import BipedParams

__all__ = ["Stance", "StanceLike", "ImpactResult", "KernelConstants", "BipedModel", "N_Q", "N_U"]

# The support leg of a call: a Stance (or 1 / 2), or an integer array of the batch shape for mixed phases.
StanceLike: TypeAlias = "Stance | int | np.integer | NDArray[np.integer]"
_Phase: TypeAlias = "int | NDArray[np.int64]"  # 0 (left support) / 1 (right support), or one per robot


class ImpactResult(NamedTuple):
    """Result of :meth:`BipedModel.impact` (Eq. 5 and the relabeling of Sect. 2.2)."""

    q_plus: NDArray[np.float64]  # (..., 8) relabeled configuration, new stance leg
    dq_plus: NDArray[np.float64]  # (..., 8) relabeled velocities just after impact
    impulse: NDArray[np.float64]  # (..., 4) N s: force on the striking foot (x, y, z), then yaw moment (N m s)
    stance_plus: Stance | NDArray[np.int64]  # the new stance leg
    trailing_foot_velocity: NDArray[np.float64]  # (..., 3) m/s, old stance foot just after impact
    heading: NDArray[np.float64]  # (...,) rad, heading of the new stance shin, dropped by the relabeling
    dq_extended_plus: NDArray[np.float64]  # (..., 12) [x, y, z, q0, q1..q8] rates after impact, old labels


class KernelConstants(NamedTuple):
    """The constants of one phase in the layout the compiled kernels take (``_generated.py``)."""

    mass_rows: NDArray[np.float64]  # k of mass_rows / mass_jac_rows (sqrt(m) and lengths folded in)
    points: NDArray[np.float64]  # k of points_jacobians / dynamics_terms
    sqrt_masses: NDArray[np.float64]  # (5,) stance shin, stance thigh, torso, swing thigh, swing shin
    masses: NDArray[np.float64]  # (5,) kg, the same order


_PHASE_OF_STANCE: dict[object, int] = {Stance.LEFT: 0, Stance.RIGHT: 1}  # also finds 1 and 2 (IntEnum hashes)


def _as_state(x: ArrayLike, name: str, size: int = N_Q) -> NDArray[np.float64]:
    """A private C-contiguous, writeable float64 copy of x (..., size): the one array type
    the kernels are compiled for (a view or a read-only array would compile another)."""
    arr = np.array(x, dtype=np.float64, order="C")
    shape = arr.shape
    if not shape or shape[-1] != size:
        raise ValueError(f"{name} must have shape ({size},) or (..., {size}); found {shape}")
    return arr


class BipedModel:
    """Stateless dynamics of the biped: ``D(q) ddq + H(q, dq) = B u`` (Eq. 3)."""

    def __init__(self, params: BipedParams | None = None) -> None:
        if params is None:
            params = BipedParams()
        if not isinstance(params, BipedParams):
            raise TypeError(f"params must be a BipedParams, found {type(params).__name__}")
        self.params = p = params
        # Per phase (left, right support): the chain's link lengths and masses, stance leg first.
        lengths = ((p.L1, p.L2, p.W, p.L3, p.L4, p.L5), (p.L5, p.L4, -p.W, p.L3, p.L2, p.L1))
        masses = ((p.m1, p.m2, p.m3, p.m4, p.m5), (p.m5, p.m4, p.m3, p.m2, p.m1))
        self._tables = kernels.phase_tables(lengths, masses, p.g)
        backend = kernels.CompiledKernels if kernels.AVAILABLE else kernels.NumpyKernels
        self._kernels = backend(self._tables)
        self._masses = self._tables.masses.copy()  # (2, 5), indexed by phase
        self._masses.setflags(write=False)
        B = np.zeros((N_Q, N_U))
        B[2:, :] = np.eye(N_U)
        B.setflags(write=False)
        self._B = B

    def __repr__(self) -> str:
        return f"BipedModel({self.params!r})"

    def kernel_constants(self, stance: StanceLike) -> KernelConstants:
        """The phase's constants as the compiled kernels take them (see :class:`KernelConstants`)."""
        phase = self._phase(stance, ())
        t = self._tables
        return KernelConstants(np.array(t.mass_rows[phase]), np.array(t.points[phase]), np.sqrt(t.masses[phase]),
                               np.array(t.masses[phase]))

    # ------------------------------------------------------------------ inputs
    def _phase(self, stance: StanceLike, batch_shape: tuple[int, ...]) -> _Phase:
        """0 (left support) / 1 (right support), or the flat (N,) int64 array of them."""
        try:
            return _PHASE_OF_STANCE[stance]
        except (KeyError, TypeError):  # not 1 / 2, or an array
            pass
        s = np.asarray(stance)
        if s.ndim == 0:
            try:
                return _PHASE_OF_STANCE[Stance(int(s))]
            except (ValueError, TypeError):
                raise ValueError(f"stance must be Stance.LEFT (1) or Stance.RIGHT (2), found {stance!r}") from None
        if s.shape != batch_shape:
            raise ValueError(f"stance array must have the batch shape {batch_shape}, found {s.shape}")
        if not np.all((s == 1) | (s == 2)):
            raise ValueError(f"stance values must be 1 (left) or 2 (right), found {np.unique(s)}")
        flat = s.reshape(-1).astype(np.int64) - 1
        return int(flat[0]) if flat.size == 1 else flat

    @overload
    def _inputs(self, q: ArrayLike, dq: None, stance: StanceLike
                ) -> tuple[NDArray[np.float64], None, _Phase, tuple[int, ...]]: ...
    @overload
    def _inputs(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], _Phase, tuple[int, ...]]: ...

    def _inputs(self, q: ArrayLike, dq: ArrayLike | None, stance: StanceLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, _Phase, tuple[int, ...]]:
        """(qf, dqf, phase, batch shape) of a call: q and dq (if given) as (8,) (one robot) or
        (N, 8) kernel inputs, the phase (see :meth:`_phase`), the batch shape (...)."""
        q = _as_state(q, "q")
        batch_shape = q.shape[:-1]
        if dq is not None:
            dq = _as_state(dq, "dq")
            if dq.shape != q.shape:
                raise ValueError(f"dq must have the shape of q {q.shape}, found {dq.shape}")
        phase = self._phase(stance, batch_shape)
        if batch_shape:  # one robot in a batch shape runs the one-robot kernel (no thread launch)
            shape = (N_Q,) if q.size == N_Q else (-1, N_Q)
            q = q.reshape(shape)
            dq = None if dq is None else dq.reshape(shape)
        return q, dq, phase, batch_shape

    @staticmethod
    def _unflatten(x: NDArray[np.float64], batch_shape: tuple[int, ...],
                   tail: tuple[int, ...]) -> NDArray[np.float64]:
        return x.reshape(*batch_shape, *tail) if batch_shape else x

    # ------------------------------------------------------------ kinematics
    def points_and_jacobians(self, q: ArrayLike, stance: StanceLike) -> tuple[NDArray, NDArray]:
        """Positions and Jacobians of the five masses and the swing foot, in one call.

        Parameters
        ----------
        q : (..., 8) configurations.
        stance : the support leg (see the module docstring), or an array of the batch shape.

        Returns
        -------
        positions : (..., 6, 3) m, relative to the stance foot: stance shin, stance thigh,
            torso, swing thigh, swing shin (the point masses), then the swing foot.
        jacobians : (..., 6, 3, 8), d(positions)/dq in the same order.
        """
        qf, _, phase, bs = self._inputs(q, None, stance)
        positions, jacobians = self._kernels.points_jacobians(qf, phase)
        return self._unflatten(positions, bs, (6, 3)), self._unflatten(jacobians, bs, (6, 3, N_Q))

    def mass_positions(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 5, 3) m: stance shin, stance thigh, torso, swing thigh, swing shin."""
        return self.points_and_jacobians(q, stance)[0][..., :5, :]

    def mass_jacobians(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 5, 3, 8): d(mass positions)/dq."""
        return self.points_and_jacobians(q, stance)[1][..., :5, :, :]

    def swing_foot_position(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3) m, the swing foot relative to the stance foot."""
        return self.points_and_jacobians(q, stance)[0][..., FOOT, :]

    def swing_foot_jacobian(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3, 8): d(swing foot position)/dq."""
        return self.points_and_jacobians(q, stance)[1][..., FOOT, :, :]

    def swing_foot_velocity(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3) m/s."""
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        _, jac = self._kernels.points_jacobians(qf, phase)
        return self._unflatten(np.einsum("...ij,...j->...i", jac[..., FOOT, :, :], dqf), bs, (3,))

    def swing_foot_acceleration_bias(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3) m/s^2: (d/dt J_foot) dq, so that foot acceleration = J_foot ddq + this."""
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        _, _, bias = self._kernels.dynamics_terms(qf, dqf, phase)
        return self._unflatten(bias[..., FOOT, :], bs, (3,))

    def com_position(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3) m, centre of mass relative to the stance foot."""
        qf, _, phase, bs = self._inputs(q, None, stance)
        points, _ = self._kernels.points_jacobians(qf, phase)
        com = np.einsum("...i,...ij->...j", self._masses[phase], points[..., :5, :]) / self.params.total_mass
        return self._unflatten(com, bs, (3,))

    def com_jacobian(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 3, 8): d(centre of mass)/dq."""
        qf, _, phase, bs = self._inputs(q, None, stance)
        _, jac = self._kernels.points_jacobians(qf, phase)
        jc = np.einsum("...i,...ijk->...jk", self._masses[phase], jac[..., :5, :, :]) / self.params.total_mass
        return self._unflatten(jc, bs, (3, N_Q))

    def skeleton(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 7, 3) m: stance foot, knee, hip, swing hip, swing knee, swing foot, torso end."""
        qf, _, phase, bs = self._inputs(q, None, stance)
        pts = self._kernels.skeleton(qf, phase)
        foot = np.zeros((*pts.shape[:-2], 1, 3))
        return self._unflatten(np.concatenate([foot, pts], axis=-2), bs, (7, 3))

    # --------------------------------------------------------------- dynamics
    @property
    def actuation_matrix(self) -> NDArray[np.float64]:
        """(8, 6) B of Eq. 2: the torques act on q3..q8."""
        return self._B

    def dynamics(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> tuple[NDArray, NDArray]:
        """``(D, H)`` of Eq. 3 from one kinematics evaluation: (..., 8, 8) and (..., 8).

        For point masses, ``D = sum_i m_i J_i^T J_i`` and ``H = sum_i m_i J_i^T (Jdot_i dq + g e_z)``.
        """
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        D, H = self._kernels.dynamics(qf, dqf, phase)
        if not bs:
            return D, H
        return D.reshape(*bs, N_Q, N_Q), H.reshape(*bs, N_Q)

    def mass_matrix(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 8, 8) D(q) of Eq. 3, symmetric positive definite."""
        qf, _, phase, bs = self._inputs(q, None, stance)
        return self._unflatten(self._kernels.mass_matrix(qf, phase), bs, (N_Q, N_Q))

    def bias_forces(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 8) H(q, dq) = C(q, dq) dq + G(q) of Eq. 3."""
        return self.dynamics(q, dq, stance)[1]

    def gravity_forces(self, q: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 8) G(q), the gravity part of H."""
        q = _as_state(q, "q")
        return self.bias_forces(q, np.zeros_like(q), stance)

    def accelerations(self, q: ArrayLike, dq: ArrayLike, u: ArrayLike, stance: StanceLike) -> NDArray[np.float64]:
        """(..., 8) ddq from Eq. 3 (a linear solve, never an inverse)."""
        D, H = self.dynamics(q, dq, stance)
        u = _as_state(u, "u", N_U)
        rhs = np.einsum("ij,...j->...i", self._B, u) - H
        return np.linalg.solve(D, rhs[..., None])[..., 0]

    def energy(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> tuple[NDArray, NDArray]:
        """(kinetic, potential) in J, each of the batch shape. Potential is zero at foot height."""
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        points, jac = self._kernels.points_jacobians(qf, phase)
        masses = self._masses[phase]
        vel = np.einsum("...pkj,...j->...pk", jac[..., :5, :, :], dqf)
        kinetic = 0.5 * np.einsum("...p,...pk,...pk->...", masses, vel, vel)
        potential = self.params.g * np.einsum("...p,...p->...", masses, points[..., :5, 2])
        return self._unflatten(kinetic, bs, ()), self._unflatten(potential, bs, ())

    def ground_reaction_force(self, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, stance: StanceLike) -> NDArray:
        """(..., 3) N, the force of the ground on the stance foot: ``sum_i m_i (a_i + g e_z)``."""
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        ddqf = _as_state(ddq, "ddq").reshape(qf.shape)
        _, jac, bias = self._kernels.dynamics_terms(qf, dqf, phase)
        acc = np.einsum("...pkj,...j->...pk", jac[..., :5, :, :], ddqf) + bias[..., :5, :]
        acc[..., 2] += self.params.g
        return self._unflatten(np.einsum("...p,...pk->...k", self._masses[phase], acc), bs, (3,))

    # ------------------------------------------------------ relabel and impact
    def relabel(self, q: ArrayLike, stance: StanceLike) -> tuple[NDArray, NDArray]:
        """Configuration relabeling of Sect. 2.2: returns ``(q_plus, heading)``.

        The new stance shin frame is the old swing shin frame ``R5 = Rz(psi) Ry(q1+) Rx(q2+)``;
        the heading ``psi`` is dropped, and the joints reverse: ``(q3..q8)+ = (q8..q3)-``.
        """
        qf, _, _, bs = self._inputs(q, None, stance)  # validates stance
        q_plus, heading = self._kernels.relabel(qf)
        return self._unflatten(q_plus, bs, (N_Q,)), self._unflatten(heading, bs, ())

    def impact(self, q: ArrayLike, dq: ArrayLike, stance: StanceLike) -> ImpactResult:
        """Rigid impact of the swing foot (Eq. 5) followed by the relabeling (Eq. 6).

        Extended coordinates ``q_e = [x, y, z, q0, q1..q8]`` of the stance foot, its heading
        and the joints, evaluated at ``q0 = 0``. The striking foot's position and the swing
        shin heading ``psi`` are constrained: ``E = d[x_sw, y_sw, z_sw, psi_sw]/dq_e``, and
        ``[D_e, -E^T; E, 0] [dq_e+; F] = [D_e dq_e-; 0]`` is solved by LU with partial
        pivoting (``kernels.impact_one``); a singular system gives nan, not an exception.
        """
        qf, dqf, phase, bs = self._inputs(q, dq, stance)
        q_plus, dq_plus, impulse, dq_e_plus, heading = self._kernels.impact(qf, dqf, phase)
        s = np.asarray(stance)
        stance_plus = Stance(int(s)).other if s.ndim == 0 else np.where(s == 1, 2, 1)
        return ImpactResult(
            q_plus=self._unflatten(q_plus, bs, (N_Q,)),
            dq_plus=self._unflatten(dq_plus, bs, (N_Q,)),
            impulse=self._unflatten(impulse, bs, (4,)),
            stance_plus=stance_plus,
            trailing_foot_velocity=self._unflatten(dq_e_plus[..., :3], bs, (3,)),
            heading=self._unflatten(heading, bs, ()),
            dq_extended_plus=self._unflatten(dq_e_plus, bs, (N_Q + 4,)),
        )
