"""One walking step of the closed-loop hybrid system (paper Eq. 7), for one robot or many.

A step starts from the post-impact state ``x+`` of phase v, with ``h_c`` fitted to it
(Eq. 18), and ends at the guard ``S_v^{v+1}`` (see ``systems.py``). Two modes: ``"hzd"``, the
2-DOF zero dynamics (exact on the manifold), and ``"full"``, the 16-dim closed loop under the
inner loop of Eq. 25.

The step is one compiled kernel for both modes (:func:`step_robots`), a loop over a range of
robots that calls the mode's system (``systems.py``) and its event integrator
(``integrate.py``) through their addresses: each robot with DOP853 at its own adaptive step
size, the guard located on its
dense output, the validity figures taken at every accepted point (at most ``max_step``
apart). A large batch runs the kernel on several threads at once, each on its own range of
robots (``_jit.run_batch``), so robots never share a step size and a failure stays with its
robot. The kernel ends with the impact map at ``x^-`` (Eq. 5 and the relabeling), which
gives the next step's ``x+``, and its checks (impulse inside the friction cone, lift-off).
A physical failure is a result (``StepResult.failure``), never an exception.

The section coordinate is ``z = (q2, dtheta, dq2)`` at the pre-impact state: on the guard,
theta follows from q2, so these three numbers chart ``S ∩ Z``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Generic, NamedTuple, TypeAlias, TypeVar

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import (
    BOOL,
    F8,
    I8,
    by_reference,
    dereference,
    f8,
    i8,
    jit,
    kernel_array,
    named_tuple,
    run_batch,
    signature,
    view,
)
from asym_biped_env.constraints.compiled import fit_hc, pack_constraint, pack_phase
from asym_biped_env.constraints.virtual import OFF_ORBIT_RULES, PhaseSpec, StepConstraint
from asym_biped_env.coordinates import N_Q, N_U, Stance, section_coordinates, theta_of
from asym_biped_env.hybrid import systems
from asym_biped_env.hybrid.integrate import (
    FIRST_SYSTEM_STATUS,
    NO_EVENT,
    REACHED_EVENT,
    STEP_SIZE_UNDERFLOW,
    memory_size,
)
from asym_biped_env.hybrid.integrate import SETTINGS as INTEGRATOR_SETTINGS
from asym_biped_env.hybrid.systems import FAILURE_REASONS
from asym_biped_env.model.biped import BipedModel, ImpactResult
from asym_biped_env.model.kernels import call_impact
from asym_biped_env.motion import MotionGains

__all__ = ["FAILURE_REASONS", "RELAXED", "StepOptions", "StepResult", "MonitoredOutputs", "simulate_step",
           "simulate_steps", "section_coordinates", "MODES"]

MODES = ("hzd", "full")

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place

(NO_IMPACT, THETA_REVERSAL, NEGATIVE_NORMAL_FORCE, SLIP, SCUFFING, FALL, TORQUE_LIMIT, SINGULAR_DECOUPLING,
 SOLVER_FAILURE, IMPACT_IMPULSE, IMPACT_SLIP, NO_LIFT_OFF) = FAILURE_REASONS


@dataclass(frozen=True)
class StepOptions:
    """Integration settings and validity limits of a step."""

    dt: float | None = None  # s, fixed-step RK4 (for studies that need a fixed grid); None: adaptive DOP853
    t_max: float = 1.5  # s, a step longer than this has missed its impact
    friction_coefficient: float = 0.6  # mu: slip when |F_t| / F_n exceeds it
    min_normal_force: float = 0.0  # N, below this the stance foot would leave the ground
    fall_height: float = 0.3  # m, stance hip below this height is a fall
    guard_fraction: float = 0.5  # the guard is armed once s passes this
    torque_limit: float | None = None  # N m, full mode: |u| above this fails the step
    decoupling_tolerance: float = 1e-3  # smallest singular value of (dy/dq) D^-1 B
    check_decoupling: bool = True
    # True: record sigma_min at every point (min_decoupling_sigma). False: the exact test
    # sigma_min > decoupling_tolerance alone, 2 us cheaper per point; min_decoupling_sigma is NaN.
    measure_decoupling: bool = True
    scuff_tolerance: float = 1e-6  # m, swing foot below -this before the guard is armed
    gains: MotionGains = field(default_factory=MotionGains)
    record: bool = False  # keep trajectories (t, q, dq, ddq, u, grf) for plots, sampled every record_dt
    record_dt: float = 1e-3  # s, spacing of the recorded samples (from the dense output)
    rule: str = "hc"  # off-orbit rule after impact: "hc" (Eq. 18) or "bezier"
    hc_fraction: float = 0.5  # h_c vanishes this far from theta+ to theta_f
    rtol: float = 1e-8  # adaptive DOP853: relative tolerance of the local error
    atol: float = 1e-8  # adaptive DOP853: absolute tolerance (rad, rad/s)
    max_step: float = 0.015  # s, adaptive DOP853: largest step (longer ones fool the error estimate; checks per step)

    def __post_init__(self) -> None:
        positive = ("t_max", "friction_coefficient", "fall_height", "guard_fraction",
                    "decoupling_tolerance", "hc_fraction", "rtol", "atol", "max_step", "record_dt")
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"StepOptions.{name} must be finite and positive, found {value}")
        if self.dt is not None and not (np.isfinite(self.dt) and 0 < self.dt < 0.1):
            raise ValueError(f"StepOptions.dt must be in (0, 0.1) s, found {self.dt}")
        if self.torque_limit is not None and not (np.isfinite(self.torque_limit) and self.torque_limit > 0):
            raise ValueError(f"StepOptions.torque_limit must be None or positive, found {self.torque_limit}")

    @property
    def adaptive(self) -> bool:
        """True when the step runs the adaptive DOP853 (no fixed dt)."""
        return self.dt is None

    def initial_step(self, mode: str) -> float:
        return min(self.max_step, 1e-2 if mode == "hzd" else 2e-3)

    def limits(self, stance: Stance) -> NDArray:
        """The validity limits and gains as the kernels take them (``systems.LIMITS``)."""
        g = self.gains
        values = {"mu": self.friction_coefficient, "min_normal_force": self.min_normal_force,
                  "fall_height": self.fall_height, "guard_fraction": self.guard_fraction,
                  "torque_limit": np.inf if self.torque_limit is None else self.torque_limit,
                  "decoupling_tolerance": self.decoupling_tolerance,
                  "check_decoupling": float(self.check_decoupling),
                  "measure_decoupling": float(self.measure_decoupling), "scuff_tolerance": self.scuff_tolerance,
                  "kp_over_eps2": g.kp / g.epsilon**2, "kd_over_eps": g.kd / g.epsilon,
                  "side": 1.0 if stance == Stance.LEFT else -1.0}  # the swing foot is at +y in left support
        return np.array([values[name] for name in systems.LIMITS])

    def settings(self, mode: str) -> NDArray:
        """The integrator's settings (``integrate.SETTINGS``)."""
        values = {"t_max": self.t_max, "rtol": self.rtol, "atol": self.atol, "initial_step": self.initial_step(mode),
                  "max_step": self.max_step, "fixed_dt": self.dt or 0.0,
                  "record_dt": self.record_dt if self.record else 0.0}
        return np.array([values[name] for name in INTEGRATOR_SETTINGS])


# StepResult.failure: None or the reason for one robot, a list of those for a batch
_Failure = TypeVar("_Failure", "str | None", "list[str | None]")


# Steps whose every margin is measured: the env's limits off (friction, normal force, decoupling,
# scuffing up to 5 cm), a failure only where the step itself ends (theta reversal, a fall to 1 mm,
# a missed impact, a singular solve).
RELAXED = StepOptions(friction_coefficient=1e9, min_normal_force=-1e9, fall_height=1e-3, decoupling_tolerance=1e-12,
                      measure_decoupling=False, scuff_tolerance=0.05)


@dataclass
class StepResult(Generic[_Failure]):
    """Outcome of one walking step (batched: every array has a leading robot axis)."""

    stance: Stance
    failure: _Failure  # None, or the reason; a list for a batch (simulate_steps)
    q_minus: NDArray  # (8,) pre-impact configuration
    dq_minus: NDArray  # (8,) pre-impact velocities
    z: NDArray  # (3,) section coordinate (q2, dtheta, dq2) at x^-
    step_time: NDArray  # s, simulated duration of the step
    max_friction_ratio: NDArray  # max |F_t| / F_n over the step
    min_normal_force: NDArray  # N
    min_clearance: NDArray  # m, lowest swing-foot height for s in [0.1, 0.9]
    mid_clearance: NDArray  # m, swing-foot height at mid-step (s = 0.5)
    min_lateral_gap: NDArray  # m, smallest lateral distance swing foot - stance foot (legs cross if < 0)
    min_dtheta: NDArray  # rad/s, smallest theta rate over the step
    peak_torque: NDArray  # N m, max |u| over the step
    effort: NDArray  # N^2 m^2 s, integral of |u|^2 dt
    min_decoupling_sigma: NDArray  # smallest singular value of (dy/dq) D^-1 B seen
    monitor_decoupling_sigma: NDArray  # the same for the monitored outputs (nan if none)
    peak_output_error: NDArray  # largest |y| of the outputs (Eq. 12): 0 in hzd, the tracking error in full order
    peak_output_rate_error: NDArray  # largest |dy/dt|
    step_length: NDArray  # m, distance between the feet at impact along the walking axis
    impact: ImpactResult | None  # impact map at x^- (the next step's x+), None if failed earlier
    trajectory: dict | None = None  # t, q, dq, ddq, u, grf when recorded
    rhs_evaluations: NDArray | None = None  # right-hand sides the integrator evaluated

    @property
    def ok(self) -> bool | NDArray[np.bool_]:
        if isinstance(self.failure, list):
            return np.array([f is None for f in self.failure])
        return self.failure is None


@dataclass(frozen=True)
class MonitoredOutputs:
    """A second output selection whose decoupling matrix is watched along the step.

    On the nominal orbit every selection yields the same motion, so a gait designed with the
    actuated outputs can be checked for another selection's decoupling: its ``q2*'(theta)``
    is the step's own ``dq2 / dtheta``. ``M13`` (6, 6) or (n, 6, 6), ``N`` (6,) or (n, 6).
    """

    M13: NDArray
    N: NDArray


# ------------------------------------------------------------------------------ kernels
class ImpactArrays(NamedTuple):
    """The impact map at every robot's pre-impact state (NaN for robots that did not reach it)."""

    q_plus: NDArray  # (n, 8)
    dq_plus: NDArray  # (n, 8)
    impulse: NDArray  # (n, 4)
    dq_extended_plus: NDArray  # (n, 12)
    heading: NDArray  # (n,)
    step_length: NDArray  # (n,)

    @classmethod
    def empty(cls, n: int) -> ImpactArrays:
        return cls(*(np.full((n, *shape), np.nan) for shape in ((N_Q,), (N_Q,), (4,), (N_Q + 4,), (), ())))


# Each robot's work memory, one row of the kernels' ``work``: its PhaseParams' arrays, then
# the integrator's.
WORK_SIZE = systems.N_WORK + memory_size(2 * N_Q)


@jit
def _row(a: _Array, r: int) -> _Array:
    """Row r of a per-robot array, or its only row when all robots share it."""
    return a[r % a.shape[0]]


# The step kernel's arguments, in this order.
KERNEL_ARGS = ("mode", "functions", "x0", "robot", "bezier", "hc", "N", "M13", "roll_breaks", "roll_coeffs",
               "roll_ends", "uses_roll", "monitor_N", "monitor_M13", "has_monitor", "mass_k", "points_k", "sqrt_m",
               "masses", "controller_k", "own_model", "limits", "settings", "stats", "q_plus", "dq_plus",
               "hc_fraction")


@jit(inline=True)
def _impact(r: int, address: int, q_minus: _Array, dq_minus: _Array, points_k: _Array, masses: _Array, mu: float,
            points: _Array, impact: ImpactArrays) -> int:
    """Eq. (5) and the relabeling at robot r's pre-impact state (``kernels.impact_one`` at
    ``address``), into its row of ``impact`` (q+, dq+, impulse, dq_e+, heading, step length;
    ``IMPACT_FIELDS``), ``points`` the kinematics of q^- (``points_jacobians``); its status."""
    q_plus, dq_plus = impact.q_plus[r], impact.dq_plus[r]
    impulse, dq_e = impact.impulse[r], impact.dq_extended_plus[r]
    impact.heading[r] = call_impact(address, q_minus, dq_minus, points_k, masses, q_plus, dq_plus, impulse, dq_e)
    impact.step_length[r] = -points[3 * systems.FOOT]  # the robot walks toward -x
    if not impulse[2] > 0.0:
        return systems.IMPACT_IMPULSE
    if np.hypot(impulse[0], impulse[1]) > mu * impulse[2]:
        return systems.IMPACT_SLIP
    if not dq_e[2] > 0.0:  # the trailing (old stance) foot's vertical speed
        return systems.NO_LIFT_OFF
    return REACHED_EVENT


# The step kernel's signature, argument by argument (KERNEL_ARGS, then the outputs).
IMPACT_TYPE = named_tuple(ImpactArrays, f8(2), f8(2), f8(2), f8(2), f8(1), f8(1))
STEP_SIGNATURE = signature(
    I8, I8,  # first, last: the robots of this call
    I8, i8(1), f8(2), f8(2), f8(3), f8(3), f8(1), f8(2), f8(1), f8(2), f8(1), BOOL,  # mode .. uses_roll
    f8(2), f8(3), BOOL, f8(2), f8(2), f8(2), f8(2), f8(2), BOOL,  # monitor_N .. own_model
    f8(1), f8(1), f8(2), f8(2), f8(2), F8,  # limits .. hc_fraction
    f8(2), f8(2), f8(2), f8(2), i8(1), f8(1), i8(1), f8(1), IMPACT_TYPE,  # x_event .. impact
    f8(1), f8(2), f8(2), i8(1))  # record_t, record_x, witness, n_record

@jit(signature=STEP_SIGNATURE, cost=6.6)
def step_robots(first: int, last: int, mode: int, functions: NDArray[np.int64], x0: _Array, robot: _Array,
                bezier: _Array, hc: _Array, N: _Array, M13: _Array, roll_breaks: _Array, roll_coeffs: _Array,
                roll_ends: _Array, uses_roll: bool, monitor_N: _Array, monitor_M13: _Array, has_monitor: bool,
                mass_k: _Array, points_k: _Array, sqrt_m: _Array, masses: _Array, controller_k: _Array,
                own_model: bool, limits: _Array, settings: _Array,
                stats: _Array, q_plus: _Array, dq_plus: _Array, hc_fraction: float, x_event: _Array,
                q_minus: _Array, dq_minus: _Array, work: _Array, status: NDArray[np.int64], t_end: _Array,
                n_rhs: NDArray[np.int64], effort: _Array, impact: ImpactArrays, record_t: _Array, record_x: _Array,
                witness: _Array, n_record: NDArray[np.int64]) -> None:
    """The step of each robot r in first..last-1, with its own adaptive step size, then its
    impact (a batch runs this on several threads at once, each on its own range of robots:
    ``_jit.run_batch``). ``functions`` (systems.native_functions) selects the system.

    Arrays with one row (bezier, monitor, model constants) are shared by all robots; the inner
    loop of full order runs on the model of ``controller_k`` unless ``own_model`` (the plant's); row r
    of ``work`` (n, WORK_SIZE) is the robot's work memory, which its borrowed PhaseParams
    view. A robot alone in its batch may record its trajectory and witnesses into record_t
    / record_x / witness (their length bounds the recording; length 0 records nothing):
    n_record[0] samples."""
    d = x0.shape[1]
    for r in range(first, last):
        params = by_reference(systems.phase_params(
            mode, robot[r], _row(bezier, r), hc[r], N, M13, roll_breaks, roll_coeffs, roll_ends, uses_roll,
            _row(monitor_N, r), _row(monitor_M13, r), has_monitor, _row(mass_k, r), _row(points_k, r),
            _row(sqrt_m, r), limits, stats[r], functions, _row(controller_k, r), own_model, work[r]))
        p = dereference(params)
        if hc_fraction > 0.0:
            fit_hc(q_plus[r], dq_plus[r], p.robot, p.bezier, p.hc, p.N, p.roll_breaks, p.roll_coeffs, p.roll_ends,
                   p.uses_roll, hc_fraction, p.phi3)
        memory = view(work[r], systems.N_WORK, (WORK_SIZE - systems.N_WORK,))
        st, t, count, integral, recorded = systems.integrate_at(x0[r], params, settings, memory, x_event[r],
                                                                 record_t, record_x)
        t_end[r], n_rhs[r], effort[r] = t, count, integral
        f = view(p.x, 0, (d,))
        for k in range(recorded):  # the witnesses of each sample, from its own evaluation
            if systems.rhs(record_x[k], params, f)[0] == 0:
                systems.witnesses_at(f, params, witness[k])
        n_record[0] += recorded
        if st == REACHED_EVENT:
            systems.configuration_at(x_event[r], params, p.phi3, q_minus[r], dq_minus[r], p.Y)
            systems.event(x_event[r], params)  # the guard at x^- leaves the kinematics of q^- in p.points
            st = _impact(r, functions[systems.F_IMPACT], q_minus[r], dq_minus[r], p.points_k, _row(masses, r),
                         limits[systems.MU], p.points, impact)
        status[r] = st


# ------------------------------------------------------------------------ the Python side
def _initial_state(mode: str, q_plus: NDArray, dq_plus: NDArray) -> NDArray:
    if mode == "hzd":
        return np.stack([theta_of(q_plus), q_plus[:, 1], theta_of(dq_plus), dq_plus[:, 1]], axis=1)
    return np.concatenate([q_plus, dq_plus], axis=1)


def _model_constants(model: BipedModel | Sequence[BipedModel], stance: Stance) -> tuple[NDArray, ...]:
    """The plant's kernel constants (mass rows, points, sqrt(m), m), one row per robot or one for all."""
    consts: tuple[NDArray, ...]
    if isinstance(model, BipedModel):
        consts = model.kernel_constants(stance)
    else:  # one model per robot: their constants row by row
        rows = [m.kernel_constants(stance) for m in model]
        consts = tuple(np.array([getattr(c, name) for c in rows]) for name in rows[0]._fields)
    return tuple(kernel_array(np.atleast_2d(a)) for a in consts)


def _controller_constants(model: BipedModel | Sequence[BipedModel], controller: BipedModel | None,
                          stance: Stance) -> tuple[NDArray, bool]:
    """(controller_k, own_model): the inner loop's model's mass-row constants, and whether that
    model is every robot's own (then the kernel runs Eq. 16 on the plant's, exactly as before)."""
    plants = [model] if isinstance(model, BipedModel) else list(model)
    if controller is None or all(m.params == controller.params for m in plants):
        return np.zeros((1, 1)), True
    return kernel_array(np.atleast_2d(controller.kernel_constants(stance).mass_rows)), False


def _kernel_args(model: BipedModel | Sequence[BipedModel], phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                 beta: NDArray | None, mode: str, options: StepOptions, monitor: MonitoredOutputs | None,
                 controller: BipedModel | None) -> tuple:
    """The kernels' arguments (:data:`KERNEL_ARGS`) but x0. With the paper's rule (Eq. 18)
    the kernel fits h_c to each robot's post-impact state; the Bezier rule is fitted here."""
    n = q_plus.shape[0]
    beta = np.zeros((n, N_U)) if beta is None else np.broadcast_to(beta, (n, N_U))
    if options.rule == "hc":
        packed, hc_fraction = pack_phase(phase, beta), options.hc_fraction
    else:
        constraint = StepConstraint.from_post_impact(phase, q_plus, dq_plus, beta, options.rule, options.hc_fraction)
        packed, hc_fraction = pack_constraint(constraint), 0.0
    if monitor is None:
        mon_N, mon_M13, has_monitor = np.zeros((1, N_U)), np.zeros((1, N_U, N_U)), False
    else:
        mon_N = kernel_array(np.reshape(monitor.N, (-1, N_U)))
        mon_M13 = kernel_array(np.reshape(monitor.M13, (-1, N_U, N_U)))
        has_monitor = True
    controller_k, own_model = _controller_constants(model, controller, phase.stance)
    return (MODES.index(mode), _native_functions(MODES.index(mode)), packed.robot, packed.bezier, packed.hc,
            packed.N, packed.M13, packed.roll_breaks, packed.roll_coeffs, packed.roll_ends, packed.uses_roll, mon_N,
            mon_M13, has_monitor, *_model_constants(model, phase.stance), controller_k, own_model,
            options.limits(phase.stance), options.settings(mode), systems.initial_stats(n), kernel_array(q_plus),
            kernel_array(dq_plus), float(hc_fraction))


@functools.cache
def _native_functions(mode: int) -> NDArray[np.int64]:
    """The kernels of a mode's system (systems.native_functions), looked up once per process."""
    return systems.native_functions(mode)


def _failure(status: int) -> str | None:
    if status == REACHED_EVENT:
        return None
    if status == NO_EVENT:
        return NO_IMPACT
    if status == STEP_SIZE_UNDERFLOW:
        return SOLVER_FAILURE
    return FAILURE_REASONS[status - FIRST_SYSTEM_STATUS]


def _check_inputs(q_plus: NDArray, dq_plus: NDArray, beta: NDArray | None, mode: str,
                  options: StepOptions) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, found {mode!r}")
    q_plus = np.atleast_2d(np.asarray(q_plus, dtype=float))
    dq_plus = np.atleast_2d(np.asarray(dq_plus, dtype=float))
    if q_plus.shape[-1] != N_Q or dq_plus.shape != q_plus.shape or q_plus.ndim != 2:
        raise ValueError(f"q_plus and dq_plus must both have shape (n, 8) or (8,), found "
                         f"{q_plus.shape} and {dq_plus.shape}")
    n = q_plus.shape[0]
    if beta is not None:
        beta = np.asarray(beta, dtype=float)
        if beta.shape not in ((N_U,), (n, N_U)):
            raise ValueError(f"beta must have shape (6,) or ({n}, 6), found {beta.shape}")
        if not np.all(np.isfinite(beta)):
            raise ValueError("beta must be finite")
    if options.record and n != 1:
        raise ValueError("StepOptions.record needs a single robot")
    return q_plus, dq_plus, beta


# _run's (status, t_end, n_rhs, effort, q_minus, dq_minus, impact, trajectory)
_RunResult: TypeAlias = tuple[NDArray[np.int64], _Array, NDArray[np.int64], _Array, _Array, _Array, ImpactArrays,
                              dict[str, _Array] | None]


def _run(args: tuple, x0: NDArray, record: bool, t_max: float, record_dt: float) -> _RunResult:
    """Call the kernel; returns (status, t_end, n_rhs, effort, q_minus, dq_minus, impact, trajectory)."""
    n, d = x0.shape
    x_event = np.full((n, d), np.nan)
    q_minus, dq_minus = np.full((n, N_Q), np.nan), np.full((n, N_Q), np.nan)
    impact = ImpactArrays.empty(n)
    work = np.empty((n, WORK_SIZE))
    status, t_end = np.zeros(n, dtype=np.int64), np.zeros(n)
    n_rhs, effort = np.zeros(n, dtype=np.int64), np.zeros(n)
    size = int(t_max / record_dt) + 3 if record else 0
    record_t, record_x = np.zeros(size), np.zeros((size, d))
    witness, n_record = np.zeros((size, len(systems.WITNESS))), np.zeros(1, dtype=np.int64)
    run_batch(step_robots, n, *args, x_event, q_minus, dq_minus, work, status, t_end, n_rhs, effort, impact,
              record_t, record_x, witness, n_record)
    trajectory = None
    if record:
        w = witness[:n_record[0]]
        trajectory = {"t": record_t[:n_record[0]].copy(), "q": w[:, 0:8].copy(), "dq": w[:, 8:16].copy(),
                      "ddq": w[:, 16:24].copy(), "u": w[:, 24:30].copy(), "grf": w[:, 30:33].copy(),
                      "s": w[:, systems.W_S].copy(), "decoupling_sigma": w[:, systems.W_SIGMA].copy(),
                      "monitor_decoupling_sigma": w[:, systems.W_MONITOR].copy(),
                      "output_error": w[:, systems.W_Y].copy(), "output_rate_error": w[:, systems.W_DY].copy()}
    return status, t_end, n_rhs, effort, q_minus, dq_minus, impact, trajectory


def _impact_result(impact: ImpactArrays, stance: Stance) -> ImpactResult | None:
    """The ImpactResult of the robots that reached their impact (NaN rows for the others)."""
    if not np.any(np.isfinite(impact.heading)):
        return None
    return ImpactResult(impact.q_plus, impact.dq_plus, impact.impulse, stance.other, impact.dq_extended_plus[:, :3],
                        impact.heading, impact.dq_extended_plus)


def simulate_steps(model: BipedModel | Sequence[BipedModel], phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                   beta: NDArray | None = None, mode: str = "hzd",
                   options: StepOptions | None = None, monitor: MonitoredOutputs | None = None,
                   controller: BipedModel | None = None) -> StepResult[list[str | None]]:
    """Simulate one step for a batch of robots from post-impact states (n, 8) of ``phase``.

    Parameters
    ----------
    model: the robot, or a sequence of n models (one per robot: model mismatch).
    phase: the phase's nominal constraints (``phase.stance`` supports).
    q_plus, dq_plus: (n, 8) or (8,) post-impact states.
    beta: (n, 6) or (6,) the event-based parameter of Eq. 23 (default zero).
    mode: "hzd" (zero dynamics) or "full" (full order under the inner loop).
    options: integration settings and validity limits.
    monitor: a second output selection whose decoupling matrix is watched (gait design).
    controller: mode "full": the model the inner loop (Eq. 16) computes its torques from; None,
        or the robots' own: each robot's own (the plant's, exact), as in the zero dynamics.

    Returns
    -------
    A batched :class:`StepResult` (``failure`` a list of reasons or None).
    """
    options = options or StepOptions()
    q_plus, dq_plus, beta = _check_inputs(q_plus, dq_plus, beta, mode, options)
    n = q_plus.shape[0]
    if not isinstance(model, BipedModel):
        model = list(model)
        if len(model) != n or not all(isinstance(m, BipedModel) for m in model):
            raise ValueError(f"model must be a BipedModel or a sequence of {n} BipedModels (one per robot)")
    stance = phase.stance
    if options.rule not in OFF_ORBIT_RULES:
        raise ValueError(f"StepOptions.rule must be one of {OFF_ORBIT_RULES}, found {options.rule!r}")
    if not 0.0 < options.hc_fraction <= 1.0:
        raise ValueError(f"StepOptions.hc_fraction must be in (0, 1], found {options.hc_fraction}")
    if controller is not None and not isinstance(controller, BipedModel):
        raise ValueError(f"controller must be None or a BipedModel, found {type(controller).__name__}")
    args = _kernel_args(model, phase, q_plus, dq_plus, beta, mode, options, monitor, controller)
    x0 = np.ascontiguousarray(_initial_state(mode, q_plus, dq_plus))
    args = (*args[:2], x0, *args[2:])
    status, t_end, n_rhs, effort, q_minus, dq_minus, impact, trajectory = _run(
        args, x0, options.record, options.t_max, options.record_dt)
    failure = [_failure(int(s)) for s in status]
    stats = args[KERNEL_ARGS.index("stats")]
    figures = {name: np.where(np.isfinite(stats[:, i]), stats[:, i], np.nan) if name.startswith(("min", "monitor"))
               else stats[:, i].copy() for i, name in enumerate(systems.REPORTED_STATS)}
    return StepResult(stance, failure, q_minus, dq_minus, section_coordinates(q_minus, dq_minus), t_end,
                      step_length=impact.step_length, impact=_impact_result(impact, stance),
                      trajectory=trajectory, effort=effort, rhs_evaluations=n_rhs, **figures)


def simulate_step(model: BipedModel, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                  beta: NDArray | None = None, mode: str = "hzd", options: StepOptions | None = None,
                  controller: BipedModel | None = None) -> StepResult[str | None]:
    """One step of one robot from its post-impact state (8,), (8,). See :func:`simulate_steps`."""
    q_plus = np.asarray(q_plus, dtype=float)
    dq_plus = np.asarray(dq_plus, dtype=float)
    if q_plus.shape != (N_Q,) or dq_plus.shape != (N_Q,):
        raise ValueError(f"q_plus and dq_plus must have shape (8,), found {q_plus.shape} and {dq_plus.shape}")
    if beta is not None and np.shape(beta) != (N_U,):
        raise ValueError(f"beta must have shape (6,), found {np.shape(beta)}")
    r = simulate_steps(model, phase, q_plus[None], dq_plus[None], None if beta is None else np.asarray(beta)[None],
                       mode, options, controller=controller)
    return _first(r)


def _first(r: StepResult[list[str | None]]) -> StepResult[str | None]:
    """The single-robot view of a batched result."""
    impact = None
    if r.impact is not None:
        b = r.impact  # robot 0's row of each field; the stance is shared
        impact = ImpactResult(b.q_plus[0], b.dq_plus[0], b.impulse[0], b.stance_plus, b.trailing_foot_velocity[0],
                              b.heading[0], b.dq_extended_plus[0])
    values = {}
    for name in StepResult.__dataclass_fields__:
        value = getattr(r, name)
        if name in ("stance", "trajectory"):
            values[name] = value
        elif name == "impact":
            values[name] = impact
        elif name == "failure":
            values[name] = value[0]
        elif name == "rhs_evaluations":
            values[name] = int(value[0])
        elif np.ndim(value) == 1:
            values[name] = float(value[0])
        else:
            values[name] = value[0]
    return StepResult(**values)
