"""Compiled kernels of the model: one robot, and loops over a range of robots.

Every kernel is ``@jit`` (``asym_biped_env._jit``) and takes plain float64 arrays: the state,
the phase constants ``k`` of the generated functions (``kinematics.constant_array``), and
the outputs, which it fills. The one-robot kernels (``*_one``) are what the batch kernels
(``*_batch``, robots ``first..last-1``, spread over threads by ``_jit.run_batch``) run per
robot, so a robot gets bitwise the same numbers alone or inside any batch; one robot is a
batch of one. A batch takes the constants of both phases as a table (row 0 left
support, row 1 right support) and a phase index per robot (0 / 1), so a mixed-stance batch
is one call.

* Eq. 3, ``D(q) ddq + H(q, dq) = B u``: the generated ``mass_rows`` gives the rows
  ``R = [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)]`` (15, 9) of the five point masses; then
  ``D = R8^T R8`` and ``H = R8^T r`` (:func:`dynamics_one`).
* Eq. 5, the rigid impact: the KKT system ``[D_e, -E^T; E, 0] [dq_e+; F] = [D_e dq_e-; 0]``
  in extended coordinates ``q_e = [x, y, z, q0, q1..q8]``, solved by Gaussian elimination
  with partial pivoting (:func:`solve_in_place`), then the relabeling of Sect. 2.2 (Eq. 6)
  (:func:`impact_one`). A singular system gives inf / nan, never an exception.

Array layouts (row-major): points (6, 3) are the five masses (stance shin, stance thigh,
torso, swing thigh, swing shin) then the swing foot; Jacobians (6, 3, 8); the swing-shin
rotation R5 (3, 3) and its angular-velocity Jacobian (3, 8).

When ``_generated.py`` is stale (``kinematics.GENERATED is None``) the kernels that call it
must not run: :class:`NumpyKernels` then serves the model from the numpy batch code, with the
same interface as :class:`CompiledKernels`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, TypeAlias

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import (
    F8,
    I8,
    copy_into,
    f8,
    i8,
    jit,
    native_address,
    native_caller,
    run_batch,
    signature,
    view,
)
from asym_biped_env._linalg import lu_solve
from asym_biped_env.model import kinematics

__all__ = ["AVAILABLE", "PhaseTables", "phase_tables", "CompiledKernels", "NumpyKernels",
           "dynamics_one", "mass_matrix_one", "dynamics_batch", "mass_matrix_batch",
           "points_jacobians_batch", "dynamics_terms_batch", "skeleton_batch",
           "relabel_from_rotation", "relabel_one", "relabel_batch",
           "impact_from_kinematics", "impact_one", "impact_batch", "call_impact", "IMPACT_SIGNATURE", "solve_in_place"]

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place

AVAILABLE = kinematics.GENERATED is not None  # the compiled one-robot functions are up to date

N_Q = kinematics.N_Q  # joints q1..q8
N_E = N_Q + 4  # extended coordinates x, y, z, q0, q1..q8
N_MASSES = len(kinematics.MASSES)
N_POINTS = kinematics.N_POINTS  # the five masses, then the swing foot
FOOT = kinematics.FOOT
N_ROWS, N_COLS = kinematics.SHAPES["mass_rows"][0]  # (15, 9)
ROWS_SIZE = N_ROWS * N_COLS
POSITIONS_SIZE = 3 * N_POINTS
JACOBIANS_SIZE = 3 * N_POINTS * N_Q
POINTS_SIZE = POSITIONS_SIZE + JACOBIANS_SIZE  # points_jacobians: positions, Jacobians
TERMS_SIZE = POINTS_SIZE + 3 * N_POINTS  # dynamics_terms: ..., velocity-product accelerations
SHIN_SIZE = 9 + 3 * N_Q  # shin: R5 (3, 3), angular-velocity Jacobian (3, 8)
SKELETON_SIZE = 3 * len(kinematics.SKELETON)

if AVAILABLE:
    _g = kinematics.GENERATED
    mass_rows, mass_jac_rows, shin = _g.mass_rows, _g.mass_jac_rows, _g.shin
    points_jacobians, dynamics_terms, skeleton = _g.points_jacobians, _g.dynamics_terms, _g.skeleton


# ============================================================================ Eq. 3: D and H
def _row_extents() -> tuple:
    """Per mass row (x rows of the five masses, then y, then z, as ``mass_rows`` writes them):
    how many leading joints move that mass; the rest of its Jacobian row is structurally zero."""
    first = kinematics.CHAIN_EVAL.sets[kinematics.MASSES].first  # joint j moves masses first[j]:
    if list(first) != sorted(first):
        raise ValueError("the joints moving each mass must be a leading run q1..qe")
    return tuple(sum(1 for f in first if f <= p) for p in range(N_MASSES)) * 3


ROW_EXTENTS = _row_extents()  # (2, 3, 5, 7, 8) per xyz: stance shin .. swing shin


@jit
def _mass_matrix_from_rows(rows: _Array, D: _Array) -> None:
    """D = R8^T R8 (Eq. 3) from the flat mass rows R (15, 9): sum_i m_i J_i^T J_i.

    Accumulated row by row, so every entry sums over the rows in order; the structural zeros
    of a row (the joints after its extent) are skipped; the upper triangle is mirrored."""
    D[:, :] = 0.0
    for r in range(N_ROWS):
        base, extent = r * N_COLS, ROW_EXTENTS[r]
        for i in range(extent):
            a = rows[base + i]
            if a != 0.0:
                for j in range(i, extent):
                    D[i, j] += a * rows[base + j]
    for i in range(N_Q):
        for j in range(i):
            D[i, j] = D[j, i]


@jit
def _bias_from_rows(rows: _Array, H: _Array) -> None:
    """H = R8^T r (Eq. 3): sum_i m_i J_i^T (Jdot_i dq + g e_z), r the last column of R."""
    H[:] = 0.0
    for r in range(N_ROWS):
        base = r * N_COLS
        f = rows[base + N_Q]
        for i in range(ROW_EXTENTS[r]):
            H[i] += rows[base + i] * f


@jit
def dynamics_one(q: _Array, dq: _Array, k: _Array, D: _Array, H: _Array) -> None:
    """D (8, 8) and H (8,) of Eq. 3 for one robot; ``k`` the phase's mass-row constants."""
    rows = np.empty(ROWS_SIZE)
    mass_rows(q, dq, k, rows)
    _mass_matrix_from_rows(rows, D)
    _bias_from_rows(rows, H)


@jit
def mass_matrix_one(q: _Array, k: _Array, D: _Array) -> None:
    """D (8, 8) of Eq. 3 for one robot."""
    rows = np.empty(ROWS_SIZE)
    mass_jac_rows(q, k, rows)
    _mass_matrix_from_rows(rows, D)


@jit(signature=signature(I8, I8, f8(2), f8(2), f8(2), i8(1), f8(3), f8(2)), cost=3.6, group="mass_rows")
def dynamics_batch(first: int, last: int, q: _Array, dq: _Array, k_table: _Array, phase: NDArray[np.int64], D: _Array,
                   H: _Array) -> None:
    """:func:`dynamics_one` for robots q, dq (N, 8); constants ``k_table[phase[n]]``."""
    for n in range(first, last):
        dynamics_one(q[n], dq[n], k_table[phase[n]], D[n], H[n])


@jit(signature=signature(I8, I8, f8(2), f8(2), i8(1), f8(3)), cost=1.9)
def mass_matrix_batch(first: int, last: int, q: _Array, k_table: _Array, phase: NDArray[np.int64], D: _Array) -> None:
    """:func:`mass_matrix_one` for robots q (N, 8)."""
    for n in range(first, last):
        mass_matrix_one(q[n], k_table[phase[n]], D[n])


# ============================================================================== kinematics
@jit(signature=signature(I8, I8, f8(2), f8(2), i8(1), f8(2), f8(2)), cost=0.5, group="points_jacobians")
def points_jacobians_batch(first: int, last: int, q: _Array, k_table: _Array, phase: NDArray[np.int64],
                           positions: _Array, jacobians: _Array) -> None:
    """Points (N, 18) and their Jacobians (N, 144) (flat (6, 3) and (6, 3, 8) per robot)."""
    for n in range(first, last):
        flat = np.empty(POINTS_SIZE)
        points_jacobians(q[n], k_table[phase[n]], flat)
        copy_into(positions[n], flat)
        copy_into(jacobians[n], flat[POSITIONS_SIZE:])


@jit(signature=signature(I8, I8, f8(2), f8(2), f8(2), i8(1), f8(2), f8(2), f8(2)), cost=4.6)
def dynamics_terms_batch(first: int, last: int, q: _Array, dq: _Array, k_table: _Array, phase: NDArray[np.int64],
                         positions: _Array, jacobians: _Array, bias: _Array) -> None:
    """As :func:`points_jacobians_batch`, and the velocity-product accelerations (N, 18)."""
    for n in range(first, last):
        flat = np.empty(TERMS_SIZE)
        dynamics_terms(q[n], dq[n], k_table[phase[n]], flat)
        copy_into(positions[n], flat)
        copy_into(jacobians[n], flat[POSITIONS_SIZE:])
        copy_into(bias[n], flat[POINTS_SIZE:])


@jit(signature=signature(I8, I8, f8(2), f8(2), i8(1), f8(2)), cost=0.7)
def skeleton_batch(first: int, last: int, q: _Array, k_table: _Array, phase: NDArray[np.int64], out: _Array) -> None:
    """Knee, hip, swing hip, swing knee, swing foot, torso end: out (N, 18)."""
    for n in range(first, last):
        skeleton(q[n], k_table[phase[n]], out[n])


# ============================================================ relabeling (Sect. 2.2, Eq. 6)
@jit
def _zyx_angles(rot: _Array) -> tuple[float, float, float]:
    """R = Rz(psi) Ry(a) Rx(b) -> (psi, a, b), R flat (9,) row-major."""
    psi = math.atan2(rot[3], rot[0])
    a = math.atan2(-rot[6], math.hypot(rot[7], rot[8]))
    b = math.atan2(rot[7], rot[8])
    return psi, a, b


@jit
def _relabel_configuration(q: _Array, a: float, b: float, q_plus: _Array) -> None:
    """q+ = (a, b, q8, q7, ..., q3): the new stance shin's pitch and roll, joints reversed."""
    q_plus[0] = a
    q_plus[1] = b
    for j in range(2, N_Q):
        q_plus[j] = q[N_Q + 1 - j]


@jit
def relabel_from_rotation(q: _Array, rot: _Array, q_plus: _Array) -> float:
    """Configuration relabeling (Sect. 2.2) into ``q_plus`` from the swing shin's rotation
    R5 = Rz(psi) Ry(q1+) Rx(q2+) (flat (9,)); returns the heading psi, which it drops."""
    psi, a, b = _zyx_angles(rot)
    _relabel_configuration(q, a, b, q_plus)
    return psi


@jit
def relabel_one(q: _Array, q_plus: _Array) -> float:
    """:func:`relabel_from_rotation` of one robot from its configuration."""
    flat = np.empty(SHIN_SIZE)
    shin(q, flat)
    return relabel_from_rotation(q, flat[:9], q_plus)


@jit(signature=signature(I8, I8, f8(2), f8(2), f8(1)), cost=0.7)
def relabel_batch(first: int, last: int, q: _Array, q_plus: _Array, heading: _Array) -> None:
    """:func:`relabel_one` for robots q (N, 8)."""
    for n in range(first, last):
        heading[n] = relabel_one(q[n], q_plus[n])


# ============================================================== Eq. 5: the linear algebra
@jit
def solve_in_place(A: _Array, b: _Array) -> None:
    """Solve A x = b by LU (Gaussian elimination with partial pivoting, ``_linalg.lu_solve``);
    A and b are overwritten, b by x. A singular A gives nan in x, never an exception."""
    if not lu_solve(A, b):
        b[:] = np.nan


# ======================================================================= Eq. 5: the impact
@jit
def _extended_jacobian(position: _Array, jacobian: _Array, out: _Array) -> None:
    """d(point)/d(q_e) (3, 12) at q0 = 0: [I3 | e_z x p | J] (base, heading, joints)."""
    out[:, :] = 0.0
    for i in range(3):
        out[i, i] = 1.0
        for j in range(N_Q):
            out[i, 4 + j] = jacobian[i, j]
    out[0, 3] = -position[1]
    out[1, 3] = position[0]


@jit
def _extended_mass_matrix(positions: _Array, jacobians: _Array, masses: _Array, D_e: _Array) -> None:
    """D_e (12, 12) = sum_i m_i J_e,i^T J_e,i over the five masses (extended coordinates)."""
    jac_e = np.empty((N_MASSES, 3, N_E))
    for p in range(N_MASSES):
        _extended_jacobian(positions[p], jacobians[p], jac_e[p])
    D_e[:, :] = 0.0
    for p in range(N_MASSES):  # every entry sums over the rows (mass, xyz) in order
        for c in range(3):
            row = jac_e[p, c]
            for i in range(N_E):
                weighted = masses[p] * row[i]
                if weighted != 0.0:
                    for j in range(N_E):
                        D_e[i, j] += weighted * row[j]


@jit
def _constraint_jacobian(foot: _Array, foot_jacobian: _Array, jac_w: _Array, psi: float, a: float, E: _Array) -> None:
    """E (4, 12) = d[x_sw, y_sw, z_sw, psi_sw]/dq_e: the striking foot's position and the
    heading psi of R5 = Rz(psi) Ry(a) Rx(b), whose rate is
    dpsi = w_z + tan(a) (w_x cos psi + w_y sin psi) (plus dq0)."""
    _extended_jacobian(foot, foot_jacobian, E[:3])
    E[3, :] = 0.0
    E[3, 3] = 1.0
    ta, cpsi, spsi = math.tan(a), math.cos(psi), math.sin(psi)
    for j in range(N_Q):
        E[3, 4 + j] = jac_w[2, j] + ta * (cpsi * jac_w[0, j] + spsi * jac_w[1, j])


@jit
def _kkt_system(D_e: _Array, E: _Array, dq: _Array) -> tuple[_Array, _Array]:
    """Eq. 5: [D_e, -E^T; E, 0] and [D_e dq_e-; 0], with dq_e- = [0, 0, 0, 0, dq]."""
    n_c = E.shape[0]
    kkt = np.zeros((N_E + n_c, N_E + n_c))
    rhs = np.zeros(N_E + n_c)
    for i in range(N_E):
        for j in range(N_E):
            kkt[i, j] = D_e[i, j]
    for i in range(n_c):
        for j in range(N_E):
            kkt[j, N_E + i] = -E[i, j]
            kkt[N_E + i, j] = E[i, j]
    for i in range(N_E):
        s = 0.0
        for j in range(N_Q):
            s += D_e[i, 4 + j] * dq[j]
        rhs[i] = s
    return kkt, rhs


@jit
def _relabel_velocities(dq_e_plus: _Array, jac_w: _Array, psi: float, a: float, dq_plus: _Array) -> None:
    """dq+ (Sect. 2.2): the new stance shin's pitch and roll rates from the swing shin's
    angular velocity w = J_w dq+ + dq0 e_z, and the joint rates reversed."""
    w = np.zeros(3)
    for i in range(3):
        for j in range(N_Q):
            w[i] += jac_w[i, j] * dq_e_plus[4 + j]
    w[2] += dq_e_plus[3]
    cpsi, spsi = math.cos(psi), math.sin(psi)
    dq_plus[0] = -w[0] * spsi + w[1] * cpsi  # da
    dq_plus[1] = (w[0] * cpsi + w[1] * spsi) / math.cos(a)  # db
    for j in range(2, N_Q):
        dq_plus[j] = dq_e_plus[N_E + 1 - j]


@jit
def impact_from_kinematics(q: _Array, dq: _Array, positions: _Array, jacobians: _Array, rot: _Array, jac_w: _Array,
                           masses: _Array, q_plus: _Array, dq_plus: _Array, impulse: _Array,
                           dq_extended_plus: _Array) -> float:
    """Rigid impact of the swing foot (Eq. 5) and the relabeling (Sect. 2.2, Eq. 6) from the
    kinematics of the pre-impact state: ``positions`` (6, 3), ``jacobians`` (6, 3, 8),
    ``rot`` R5 (9,), ``jac_w`` (3, 8), ``masses`` (5,).

    Fills q+ (8,), dq+ (8,), the impulse (4,) on the striking foot (force x, y, z, then yaw
    moment) and dq_e+ (12,) (old labels); returns the dropped heading psi.
    """
    psi, a, b = _zyx_angles(rot)
    D_e = np.empty((N_E, N_E))
    _extended_mass_matrix(positions, jacobians, masses, D_e)
    E = np.empty((4, N_E))
    _constraint_jacobian(positions[FOOT], jacobians[FOOT], jac_w, psi, a, E)
    kkt, sol = _kkt_system(D_e, E, dq)
    solve_in_place(kkt, sol)
    copy_into(dq_extended_plus, sol)
    copy_into(impulse, sol[N_E:])
    _relabel_configuration(q, a, b, q_plus)
    _relabel_velocities(dq_extended_plus, jac_w, psi, a, dq_plus)
    return psi


# (q, dq, k_points, masses, q_plus, dq_plus, impulse, dq_extended_plus) -> heading
IMPACT_SIGNATURE = signature(f8(1), f8(1), f8(1), f8(1), f8(1), f8(1), f8(1), f8(1), returns=F8)


@jit(signature=IMPACT_SIGNATURE, cost=8.7, group="points_jacobians")
def impact_one(q: _Array, dq: _Array, k_points: _Array, masses: _Array, q_plus: _Array, dq_plus: _Array,
               impulse: _Array, dq_extended_plus: _Array) -> float:
    """:func:`impact_from_kinematics` of one robot from its state: ``k_points`` the phase's
    constants of ``points_jacobians`` (``KernelConstants.points``), ``masses`` (5,) in chain
    order. Returns the heading psi. Other kernels call it through its address (``call_impact``)."""
    flat = np.empty(POINTS_SIZE)
    points_jacobians(q, k_points, flat)
    shin_flat = np.empty(SHIN_SIZE)
    shin(q, shin_flat)
    positions = view(flat, 0, (N_POINTS, 3))
    jacobians = view(flat, POSITIONS_SIZE, (N_POINTS, 3, N_Q))
    jac_w = view(shin_flat, 9, (3, N_Q))
    return impact_from_kinematics(q, dq, positions, jacobians, shin_flat[:9], jac_w, masses,
                                  q_plus, dq_plus, impulse, dq_extended_plus)


call_impact = native_caller("impact", IMPACT_SIGNATURE)


@jit(signature=signature(I8, I8, I8, f8(2), f8(2), f8(2), f8(2), i8(1), f8(2), f8(2), f8(2), f8(2), f8(1)),
     cost=0.3)
def impact_batch(first: int, last: int, impact: int, q: _Array, dq: _Array, k_table: _Array, mass_table: _Array,
                 phase: NDArray[np.int64], q_plus: _Array, dq_plus: _Array, impulse: _Array, dq_extended_plus: _Array,
                 heading: _Array) -> None:
    """:func:`impact_one` (at the address ``impact``) for robots q, dq (N, 8), constants and
    masses by phase."""
    for n in range(first, last):
        i = phase[n]
        heading[n] = call_impact(impact, q[n], dq[n], k_table[i], mass_table[i],
                                 q_plus[n], dq_plus[n], impulse[n], dq_extended_plus[n])


# ===================================================================== constants of a model
class PhaseTables(NamedTuple):
    """The constants of both phases: row 0 left support, row 1 right support."""

    mass_rows: NDArray[np.float64]  # (2, n) k of mass_rows / mass_jac_rows
    points: NDArray[np.float64]  # (2, n) k of points_jacobians / dynamics_terms
    skeleton: NDArray[np.float64]  # (2, n) k of skeleton
    masses: NDArray[np.float64]  # (2, 5) stance shin, stance thigh, torso, swing thigh, swing shin
    numpy_constants: tuple  # per phase {function name: constants dict}, for the numpy code


@functools.lru_cache(maxsize=1)
def _expected_sizes() -> dict:
    """Number of constants the generated code takes, per function (traced with the default
    parameters: every length and mass non-zero)."""
    from asym_biped_env.params import BipedParams

    p = BipedParams()
    lengths, masses = (p.L1, p.L2, p.W, p.L3, p.L4, p.L5), (p.m1, p.m2, p.m3, p.m4, p.m5)
    return {name: kinematics.constant_array(kinematics.constants(name, lengths, masses, p.g)).size
            for name in ("mass_rows", "points_jacobians", "skeleton")}


def phase_tables(lengths: tuple, masses: tuple, g: float) -> PhaseTables:
    """The tables of a model from, per phase (left, right): the link lengths (l_st_shin,
    l_st_thigh, w, l_torso, l_sw_thigh, l_sw_shin) and the masses in chain order."""
    numpy_constants = tuple({name: kinematics.constants(name, ls, ms, g) for name in kinematics.FUNCTIONS}
                            for ls, ms in zip(lengths, masses))
    expected = _expected_sizes()

    def table(name: str) -> _Array:
        rows = [kinematics.constant_array(K[name]) for K in numpy_constants]
        if any(r.size != expected[name] for r in rows):
            raise ValueError(f"{name}: the generated code takes {expected[name]} non-zero constants, "
                             f"found {[r.size for r in rows]} (a length or mass is zero)")
        return np.array(rows)

    return PhaseTables(table("mass_rows"), table("points_jacobians"), table("skeleton"),
                       np.array(masses, dtype=np.float64), numpy_constants)


# ========================================================================= the two back ends
# Both take q, dq of shape (8,) (one robot) or (N, 8), float64, C-contiguous and writeable, and
# ``phase`` 0 (left support) / 1 (right support), or for a batch an int64 array (N,) of them.
def _one_robot(batch_method: Callable[..., Any]) -> Callable[..., Any]:  # the methods' own types, taken as given
    """A method on batches (N, 8) that also takes one robot (8,): run it with N = 1."""
    def method(self: CompiledKernels | NumpyKernels, q: _Array, *args: Any) -> Any:
        if q.ndim > 1:
            return batch_method(self, q, *args)
        args = tuple(a[None] if isinstance(a, np.ndarray) else a for a in args)
        out = batch_method(self, q[None], *args)
        return tuple(o[0] for o in out) if isinstance(out, tuple) else out[0]

    method.__doc__ = batch_method.__doc__
    return method


class CompiledKernels:
    """The model's kinematics and dynamics from the compiled kernels above: one robot (8,) is a
    batch of one, so every call runs the same batch kernel."""

    def __init__(self, tables: PhaseTables) -> None:
        self.tables = tables

    @staticmethod
    def _phases(phase: int | NDArray[np.int64], n: int) -> NDArray[np.int64]:
        return np.full(n, phase, dtype=np.int64) if isinstance(phase, int) else phase

    @_one_robot
    def dynamics(self, q: NDArray, dq: NDArray, phase: int | NDArray[np.int64]) -> tuple[NDArray, NDArray]:
        """D (..., 8, 8) and H (..., 8) of Eq. 3."""
        n = q.shape[0]
        D, H = np.empty((n, N_Q, N_Q)), np.empty((n, N_Q))
        run_batch(dynamics_batch, n, q, dq, self.tables.mass_rows, self._phases(phase, n), D, H)
        return D, H

    @_one_robot
    def mass_matrix(self, q: NDArray, phase: int | NDArray[np.int64]) -> NDArray:
        """D (..., 8, 8) of Eq. 3."""
        n = q.shape[0]
        D = np.empty((n, N_Q, N_Q))
        run_batch(mass_matrix_batch, n, q, self.tables.mass_rows, self._phases(phase, n), D)
        return D

    @_one_robot
    def points_jacobians(self, q: NDArray, phase: int | NDArray[np.int64]) -> tuple[NDArray, NDArray]:
        """Points (..., 6, 3) and their Jacobians (..., 6, 3, 8)."""
        n = q.shape[0]
        positions, jacobians = np.empty((n, N_POINTS, 3)), np.empty((n, N_POINTS, 3, N_Q))
        run_batch(points_jacobians_batch, n, q, self.tables.points, self._phases(phase, n),
                  positions.reshape(n, POSITIONS_SIZE), jacobians.reshape(n, JACOBIANS_SIZE))
        return positions, jacobians

    @_one_robot
    def dynamics_terms(self, q: NDArray, dq: NDArray,
                       phase: int | NDArray[np.int64]) -> tuple[NDArray, NDArray, NDArray]:
        """Points, Jacobians and velocity-product accelerations (d/dt J) dq (..., 6, 3)."""
        n = q.shape[0]
        positions, bias = np.empty((n, N_POINTS, 3)), np.empty((n, N_POINTS, 3))
        jacobians = np.empty((n, N_POINTS, 3, N_Q))
        run_batch(dynamics_terms_batch, n, q, dq, self.tables.points, self._phases(phase, n),
                  positions.reshape(n, POSITIONS_SIZE), jacobians.reshape(n, JACOBIANS_SIZE),
                  bias.reshape(n, POSITIONS_SIZE))
        return positions, jacobians, bias

    @_one_robot
    def skeleton(self, q: NDArray, phase: int | NDArray[np.int64]) -> NDArray:
        """Knee, hip, swing hip, swing knee, swing foot, torso end (..., 6, 3)."""
        n = q.shape[0]
        out = np.empty((n, SKELETON_SIZE))
        run_batch(skeleton_batch, n, q, self.tables.skeleton, self._phases(phase, n), out)
        return out.reshape(n, SKELETON_SIZE // 3, 3)

    @_one_robot
    def relabel(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """q+ (..., 8) and the heading (...,) of Sect. 2.2."""
        q_plus, heading = np.empty_like(q), np.empty(q.shape[0])
        run_batch(relabel_batch, q.shape[0], q, q_plus, heading)
        return q_plus, heading

    @_one_robot
    def impact(self, q: NDArray, dq: NDArray, phase: int | NDArray[np.int64]) -> tuple[NDArray, ...]:
        """q+, dq+, impulse (..., 4), dq_e+ (..., 12), heading: Eq. 5 and the relabeling."""
        n = q.shape[0]
        q_plus, dq_plus = np.empty_like(q), np.empty_like(q)
        impulse, dq_e, heading = np.empty((n, 4)), np.empty((n, N_E)), np.empty(n)
        run_batch(impact_batch, n, native_address(impact_one), q, dq, self.tables.points, self.tables.masses,
                  self._phases(phase, n), q_plus, dq_plus, impulse, dq_e, heading)
        return q_plus, dq_plus, impulse, dq_e, heading


class NumpyKernels:
    """The interface of :class:`CompiledKernels` from the numpy batch code of ``kinematics``
    (the fallback while ``_generated.py`` is stale): slower, the same numbers to rounding."""

    def __init__(self, tables: PhaseTables) -> None:
        self.tables = tables

    # fn: kinematics.batch or dynamics_batch, whose H is None without dq (Any: mypy cannot tell it is not None here)
    def _by_phase(self, phase: int | NDArray[np.int64], fn: Callable[..., Sequence[Any]],
                  *arrays: _Array) -> Sequence[_Array]:
        """``fn(phase, *arrays)`` -> tuple of (N, ...) arrays, split by phase when mixed."""
        if isinstance(phase, int):
            return fn(phase, *arrays)
        out = None
        for p in (0, 1):
            idx = np.flatnonzero(phase == p)
            if idx.size == 0:
                continue
            res = fn(p, *(a[idx] for a in arrays))
            if out is None:
                out = tuple(np.empty((phase.size, *r.shape[1:])) for r in res)
            for o, r in zip(out, res):
                o[idx] = r
        return out if out is not None else fn(0, *arrays)

    def _batch(self, name: str, phase: int | NDArray[np.int64], q: _Array,
               dq: _Array | None = None) -> Sequence[_Array]:
        constants = self.tables.numpy_constants
        if dq is None:
            return self._by_phase(phase, lambda p, q: kinematics.batch(name, q, None, constants[p][name]), q)
        return self._by_phase(phase, lambda p, q, dq: kinematics.batch(name, q, dq, constants[p][name]), q, dq)

    @_one_robot
    def dynamics(self, q: _Array, dq: _Array, phase: int | NDArray[np.int64]) -> Sequence[_Array]:
        constants = self.tables.numpy_constants
        return self._by_phase(phase, lambda p, q, dq: kinematics.dynamics_batch(q, dq, constants[p]["mass_rows"]),
                              q, dq)

    @_one_robot
    def mass_matrix(self, q: _Array, phase: int | NDArray[np.int64]) -> _Array:
        constants = self.tables.numpy_constants
        D, = self._by_phase(phase, lambda p, q: kinematics.dynamics_batch(q, None, constants[p]["mass_rows"])[:1], q)
        return D

    @_one_robot
    def points_jacobians(self, q: _Array, phase: int | NDArray[np.int64]) -> tuple[_Array, ...]:
        return tuple(self._batch("points_jacobians", phase, q))

    @_one_robot
    def dynamics_terms(self, q: _Array, dq: _Array, phase: int | NDArray[np.int64]) -> tuple[_Array, ...]:
        return tuple(self._batch("dynamics_terms", phase, q, dq))

    @_one_robot
    def skeleton(self, q: _Array, phase: int | NDArray[np.int64]) -> _Array:
        return self._batch("skeleton", phase, q)[0]

    @_one_robot
    def relabel(self, q: _Array) -> tuple[_Array, _Array]:
        rot, _ = kinematics.batch("shin", q, None, {})
        q_plus, heading = np.empty_like(q), np.empty(q.shape[0])
        for n in range(q.shape[0]):
            heading[n] = relabel_from_rotation(q[n], rot[n].reshape(-1), q_plus[n])
        return q_plus, heading

    @_one_robot
    def impact(self, q: _Array, dq: _Array, phase: int | NDArray[np.int64]) -> tuple[_Array, ...]:
        positions, jacobians = self.points_jacobians(q, phase)
        rot, jac_w = kinematics.batch("shin", q, None, {})
        masses = self.tables.masses[phase]
        masses = np.broadcast_to(masses, (q.shape[0], N_MASSES)) if masses.ndim == 1 else masses
        q_plus, dq_plus = np.empty_like(q), np.empty_like(q)
        impulse, dq_e, heading = np.empty((q.shape[0], 4)), np.empty((q.shape[0], N_E)), np.empty(q.shape[0])
        for n in range(q.shape[0]):
            heading[n] = impact_from_kinematics(q[n], dq[n], positions[n], jacobians[n], rot[n].reshape(-1),
                                                jac_w[n], np.ascontiguousarray(masses[n]),
                                                q_plus[n], dq_plus[n], impulse[n], dq_e[n])
        return q_plus, dq_plus, impulse, dq_e, heading
