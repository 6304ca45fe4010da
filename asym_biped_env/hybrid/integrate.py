"""One event integrator for autonomous ODEs: DOP853 with dense output and terminal-event location.

A *system* is four compiled functions of the state ``x`` (d,) and its parameters ``p`` (any
value the system defines: a walking step's is a pointer to its ``PhaseParams``), bound into an
integrator by :func:`make_event_integrator`:

``rhs(x, p, f) -> (status, integrand)``
    writes ``f = dx/dt``; ``status`` is 0, or a failure code > 0 of the system (say a
    singular linear system); ``integrand`` is a scalar that is integrated along the solution
    with the step's own quadrature weights (the effort ``|u|^2`` of a walking step).
``event(x, p) -> (g, armed)``
    the terminal event: it happens where ``g`` crosses from > 0 to <= 0 between two
    accepted points while ``armed`` holds at the later one.
``accept(t, x_prev, f_prev, x, f, h, p) -> status``
    called at the initial point (``h = 0``), at every accepted point and at the event point:
    validity checks and running figures (kept by the system in ``p``); a code > 0 stops.
    It is called right after ``rhs`` was evaluated at its point (with at most ``event`` at
    the same point in between), so a system may read the terms of that evaluation from its
    work memory in ``p`` instead of computing them again.
``limit_step(x, f, p, h) -> h``
    may shorten the next step, so that it ends at a kink of the right-hand side ahead
    (an embedded error estimate rejects steps across a kink again and again).

The method is DOP853 (``dop853.py``, Hairer, Norsett & Wanner 1993) with SciPy's step-size
control and error norm, and its 7th-order continuous extension; the event is located on that
extension by the Illinois method. ``fixed_dt > 0`` selects the classical fixed-step RK4
instead (a cubic Hermite interpolant then serves as the dense output): only for figures or
studies that need a fixed grid. ``record_dt > 0`` samples the solution on the grid
``0, record_dt, 2 record_dt, ...`` from the dense output (the integration itself is
unchanged), and appends the event point (or the accepted point that stopped it).
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, TypeAlias, cast

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import copy_into, cut_matrix, cut_vector, jit
from asym_biped_env.hybrid.dop853 import E3, E5, N_STAGES, N_STAGES_EXTENDED, ORDER, A, B, D

__all__ = ["make_event_integrator", "memory_size", "hermite_value", "SETTINGS", "N_SETTINGS", "REACHED_EVENT",
           "NO_EVENT", "STEP_SIZE_UNDERFLOW", "FIRST_SYSTEM_STATUS", "H_MIN"]

# Integrator settings, one float array; the names index it.
SETTINGS = ("t_max", "rtol", "atol", "initial_step", "max_step", "fixed_dt", "record_dt")
T_MAX, RTOL, ATOL, INITIAL_STEP, MAX_STEP, FIXED_DT, RECORD_DT = range(len(SETTINGS))
N_SETTINGS = len(SETTINGS)

# Status codes of the integrator; a system's own codes start at FIRST_SYSTEM_STATUS.
REACHED_EVENT = 0
NO_EVENT = 1  # t_max reached first
STEP_SIZE_UNDERFLOW = 2  # no acceptable step above H_MIN (the solution is not finite there)
FIRST_SYSTEM_STATUS = 8

H_MIN = 1e-9  # s, the smallest step tried
EVENT_ITERATIONS = 40  # Illinois iterations at most
EVENT_TOLERANCE = 1e-13  # |g| at the located event

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place
_Params: TypeAlias = tuple[Any, ...]  # a system's own parameters p (systems.PhaseParams for a walking step)
# A system's compiled functions (see the module docstring) and the integrator's parts built on them; their
# arguments are arrays, floats and p, as the inner functions below declare.
_Rhs: TypeAlias = Callable[..., tuple[int, float]]
_Event: TypeAlias = Callable[..., tuple[float, bool]]
_Accept: TypeAlias = Callable[..., int]
_LimitStep: TypeAlias = Callable[..., float]
_Integrate: TypeAlias = Callable[..., tuple[int, float, int, float, int]]


# ------------------------------------------------------------------------------ arithmetic
@jit
def _combine(x: _Array, h: float, coeffs: _Array, K: _Array, n_stages: int, out: _Array) -> None:
    """out = x + h sum_j coeffs[j] K[j] over the first ``n_stages`` stages."""
    for i in range(x.size):
        acc = 0.0
        for j in range(n_stages):
            if coeffs[j] != 0.0:
                acc += coeffs[j] * K[j, i]
        out[i] = x[i] + h * acc


@jit
def _error_norm(K: _Array, f_new: _Array, x: _Array, x_new: _Array, h: float, rtol: float, atol: float) -> float:
    """SciPy's DOP853 error norm of a step (< 1 is accepted); inf when not finite."""
    n5 = 0.0
    n3 = 0.0
    for i in range(x.size):
        scale = atol + max(abs(x[i]), abs(x_new[i])) * rtol
        e5 = E5[N_STAGES] * f_new[i]
        e3 = E3[N_STAGES] * f_new[i]
        for j in range(N_STAGES):
            e5 += E5[j] * K[j, i]
            e3 += E3[j] * K[j, i]
        n5 += (e5 / scale) ** 2
        n3 += (e3 / scale) ** 2
    if not (np.isfinite(n5) and np.isfinite(n3)):
        return np.inf
    denom = n5 + 0.01 * n3
    if denom <= 0.0:
        return 0.0
    return abs(h) * n5 / np.sqrt(denom * x.size)


@jit
def _dense_coefficients(x: _Array, x_new: _Array, f_new: _Array, K: _Array, h: float, F: _Array) -> None:
    """Rows of DOP853's continuous extension (SciPy's construction); K holds all 16 stages."""
    for i in range(x.size):
        delta = x_new[i] - x[i]
        F[0, i] = delta
        F[1, i] = h * K[0, i] - delta
        F[2, i] = 2.0 * delta - h * (f_new[i] + K[0, i])
        for m in range(D.shape[0]):
            acc = 0.0
            for j in range(N_STAGES_EXTENDED):
                acc += D[m, j] * K[j, i]
            F[3 + m, i] = h * acc


@jit
def _dense_value(F: _Array, x: _Array, tau: float, out: _Array) -> None:
    """The continuous extension at tau in [0, 1] of the step."""
    n_rows = F.shape[0]
    for i in range(x.size):
        y = 0.0
        for r in range(n_rows):
            y += F[n_rows - 1 - r, i]
            y *= tau if r % 2 == 0 else 1.0 - tau
        out[i] = y + x[i]


@jit
def _hermite_coefficients(x: _Array, f: _Array, x_new: _Array, f_new: _Array, h: float, F: _Array) -> None:
    """The cubic Hermite interpolant of a fixed step, in the rows of :func:`_dense_value`:
    y(tau) = x + tau (delta + (1 - tau) (h f - delta + tau (2 delta - h (f + f_new))))."""
    for i in range(x.size):
        delta = x_new[i] - x[i]
        F[0, i] = delta
        F[1, i] = h * f[i] - delta
        F[2, i] = 2.0 * delta - h * (f[i] + f_new[i])
        for m in range(3, F.shape[0]):
            F[m, i] = 0.0


@jit
def _partial_integral(q: _Array, q_new: float, step_integral: float, h: float, tau: float, fixed: bool) -> float:
    """The integral of the integrand over the first tau of a step, on the step's dense
    output: the integral as one more state component, whose stages are the integrand's."""
    stages = np.empty((N_STAGES_EXTENDED, 1))
    for s in range(N_STAGES_EXTENDED):
        stages[s, 0] = q[s]
    stages[N_STAGES, 0] = q_new
    start, end, rate_end = np.zeros(1), np.array([step_integral]), np.array([q_new])
    F = np.empty((7, 1))
    if fixed:
        _hermite_coefficients(start, stages[0], end, rate_end, h, F)
    else:
        _dense_coefficients(start, end, rate_end, stages, h, F)
    out = np.empty(1)
    _dense_value(F, start, tau, out)
    return out[0]


@jit
def _step_integral(q: _Array, h: float, fixed: bool) -> float:
    """The integrand's integral over an accepted step by the method's own weights."""
    if fixed:
        return h * (q[0] + 2.0 * q[1] + 2.0 * q[2] + q[3]) / 6.0
    total = 0.0
    for s in range(N_STAGES):
        total += h * B[s] * q[s]
    return total


@jit
def hermite_value(x0: _Array, f0: _Array, x1: _Array, f1: _Array, h: float, tau: float, out: _Array) -> None:
    """The cubic Hermite interpolant through (x0, f0) and (x1, f1) over a step h, at tau."""
    F = np.empty((7, x0.size))
    _hermite_coefficients(x0, f0, x1, f1, h, F)
    _dense_value(F, x0, tau, out)


@jit
def _step_factor(err: float) -> float:
    """SciPy's step-size factor after an error norm ``err`` (safety 0.9, within [0.2, 10])."""
    if err == 0.0:
        return 10.0
    return min(10.0, max(0.2, 0.9 * err ** (-1.0 / ORDER)))


# ----------------------------------------------------------------------------- the factory
def memory_size(d: int) -> int:
    """Floats of work memory the integrator needs for a state of size d (see :func:`_views`)."""
    return (N_STAGES_EXTENDED + 7 + 5) * d + N_STAGES_EXTENDED


@jit(inline=True)
def _views(memory: _Array, d: int) -> tuple[_Array, _Array, _Array, _Array, _Array, _Array, _Array, _Array]:
    """The integrator's work arrays, cut from ``memory`` (borrowed, ``_jit.borrow``): K (16, d)
    stages, q (16,) their integrands, F (7, d) dense output, and x, f, x_new, f_new, tmp (d,)."""
    K, o = cut_matrix(memory, 0, N_STAGES_EXTENDED, d)
    q, o = cut_vector(memory, o, N_STAGES_EXTENDED)
    F, o = cut_matrix(memory, o, 7, d)
    x, o = cut_vector(memory, o, d)
    f, o = cut_vector(memory, o, d)
    x_new, o = cut_vector(memory, o, d)
    f_new, o = cut_vector(memory, o, d)
    tmp, o = cut_vector(memory, o, d)
    return K, q, F, x, f, x_new, f_new, tmp


@jit(inline=True)
def _record(F: _Array, x: _Array, t: float, h: float, t_stop: float, record_dt: float, record_t: _Array,
            record_x: _Array, n_record: int, tmp: _Array) -> int:
    """Samples of the grid k record_dt within (t, t_stop] on the dense output of the
    step (t, t + h] (none unless record_dt > 0)."""
    while h > 0.0 and record_dt > 0.0 and n_record < record_t.size:
        t_k = n_record * record_dt
        if t_k > t_stop:
            break
        _dense_value(F, x, (t_k - t) / h, tmp)
        n_record = _append(t_k, tmp, record_dt, record_t, record_x, n_record)
    return n_record


@jit(inline=True)
def _append(t: float, x: _Array, record_dt: float, record_t: _Array, record_x: _Array, n_record: int) -> int:
    """One more recorded sample (the initial, event or failure point), if recording
    (record_dt > 0) and there is room."""
    if record_dt > 0.0 and n_record < record_t.size:
        record_t[n_record] = t
        copy_into(record_x[n_record], x)
        n_record += 1
    return n_record


# ------------------------------------------------------------ the system's integrator
# The parts below are templates: make_event_integrator gives each system its own copies, whose
# globals _rhs, _event, _accept and _limit_step are that system's functions and whose calls of
# one another go to the same copies. They are module-level functions with globals, not
# closures: numba's cache keys a closure by the pickle of its cells, which would differ in
# every process (a pickled dispatcher carries a per-process id).
def _unbound(*args: Any) -> Any:
    raise RuntimeError("the integrator's parts run only as a system's copies (make_event_integrator)")


_rhs: _Rhs = _unbound
_event: _Event = _unbound
_accept: _Accept = _unbound
_limit_step: _LimitStep = _unbound


def _tableau_stages(x: _Array, h: float, p: _Params, K: _Array, q: _Array, first: int, stop: int,
                    tmp: _Array) -> int:
    """Stages first..stop-1 of the DOP853 tableau into K, their integrands into q; the first
    non-zero rhs status, or 0."""
    for s in range(first, stop):
        _combine(x, h, A[s], K, s, tmp)
        status, integrand = _rhs(tmp, p, K[s])
        q[s] = integrand
        if status != 0:
            return status
    return 0


def _stages_dop853(x: _Array, f: _Array, h: float, p: _Params, K: _Array, q: _Array, x_new: _Array,
                   tmp: _Array) -> int:
    """Stages 1..11 into K (stage 0 is f) and the order-8 solution; the rhs status."""
    copy_into(K[0], f)
    status = _tableau_stages(x, h, p, K, q, 1, N_STAGES, tmp)
    if status == 0:
        _combine(x, h, B, K, N_STAGES, x_new)
    return status


def _stages_rk4(x: _Array, f: _Array, h: float, p: _Params, K: _Array, q: _Array, x_new: _Array,
                tmp: _Array) -> int:
    """The classical RK4 step: stages k2..k4 into K[1..3], the solution into x_new."""
    copy_into(K[0], f)
    for s in range(1, 4):
        frac = 1.0 if s == 3 else 0.5
        for i in range(x.size):
            tmp[i] = x[i] + frac * h * K[s - 1, i]
        status, integrand = _rhs(tmp, p, K[s])
        q[s] = integrand
        if status != 0:
            return status
    for i in range(x.size):
        x_new[i] = x[i] + (h / 6.0) * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
    return 0


def _dense_rows(x: _Array, f: _Array, x_new: _Array, f_new: _Array, h: float, p: _Params, K: _Array, q: _Array,
                fixed: bool, F: _Array, tmp: _Array) -> int:
    """Fill F with the step's dense output; the 3 extra DOP853 stages are evaluated here."""
    if fixed:
        _hermite_coefficients(x, f, x_new, f_new, h, F)
        return 0
    copy_into(K[N_STAGES], f_new)
    status = _tableau_stages(x, h, p, K, q, N_STAGES + 1, N_STAGES_EXTENDED, tmp)
    if status == 0:
        _dense_coefficients(x, x_new, f_new, K, h, F)
    return status


def _locate(F: _Array, x: _Array, g0: float, g1: float, p: _Params, out: _Array) -> float:
    """tau in [0, 1] where the event function on the dense output vanishes (Illinois); out = x(tau)."""
    lo, hi, g_lo, g_hi = 0.0, 1.0, g0, g1
    side = 0
    tau = 1.0
    for _ in range(EVENT_ITERATIONS):
        tau = min(max((lo * g_hi - hi * g_lo) / (g_hi - g_lo), lo), hi)
        _dense_value(F, x, tau, out)
        g, _ = _event(out, p)
        if abs(g) < EVENT_TOLERANCE:
            break
        if g > 0.0:  # the event lies later
            lo, g_lo = tau, g
            if side > 0:  # the same end twice: halve the stale end's value
                g_hi *= 0.5
            side = 1
        else:
            hi, g_hi = tau, g
            if side < 0:
                g_lo *= 0.5
            side = -1
    _dense_value(F, x, tau, out)
    return tau


def _attempt(x: _Array, f: _Array, h: float, p: _Params, K: _Array, q: _Array, x_new: _Array, f_new: _Array,
             fixed: bool, rtol: float, atol: float, tmp: _Array) -> tuple[int, float, float, int, float, bool]:
    """One step from x, retried with a smaller h while the error estimate rejects it.
    Returns (status, h taken, error norm, rhs evaluations, integrand at x_new, rejected)."""
    n_rhs, rejected = 0, False
    while True:
        if fixed:
            status = _stages_rk4(x, f, h, p, K, q, x_new, tmp)
            n_rhs += 3
        else:
            status = _stages_dop853(x, f, h, p, K, q, x_new, tmp)
            n_rhs += N_STAGES - 1
        q_new = 0.0
        if status == 0:
            status, q_new = _rhs(x_new, p, f_new)
            n_rhs += 1
        if fixed:
            err = 0.0 if status == 0 else np.inf
        else:
            err = _error_norm(K, f_new, x, x_new, h, rtol, atol) if status == 0 else np.inf
        if err < 1.0:
            return 0, h, err, n_rhs, q_new, rejected
        if fixed or h <= H_MIN:
            return (status if status != 0 else STEP_SIZE_UNDERFLOW), h, err, n_rhs, q_new, rejected
        h = max(h * max(0.2, 0.9 * err ** (-1.0 / ORDER)), H_MIN)
        rejected = True


def _start(x0: _Array, p: _Params, memory: _Array, record_dt: float, record_t: _Array,
           record_x: _Array) -> tuple[int, int, float]:
    """The work memory cleared, x0 evaluated, recorded and accepted; (status, samples
    recorded, the event function at x0)."""
    _, q, _, x, f, _, _, _ = _views(memory, x0.size)
    memory[:] = 0.0
    copy_into(x, x0)
    status, integrand = _rhs(x, p, f)
    q[0] = integrand
    n_record = _append(0.0, x, record_dt, record_t, record_x, 0)
    if status == 0:
        status = _accept(0.0, x, f, x, f, 0.0, p)
    g = _event(x, p)[0] if status == 0 else 0.0
    return status, n_record, g


def _finish_at_event(F: _Array, x: _Array, f: _Array, t: float, h: float, g_prev: float, g_new: float, p: _Params,
                     q: _Array, q_new: float, step_integral: float, fixed: bool, x_event: _Array,
                     f_event: _Array) -> tuple[int, float, float]:
    """Locate the event in the step, accept its point; (status, t_event, partial integral)."""
    tau = _locate(F, x, g_prev, g_new, p, x_event)
    partial = _partial_integral(q, q_new, step_integral, h, tau, fixed)
    status, _ = _rhs(x_event, p, f_event)  # the event point is accepted like the others
    if status == 0:
        status = _accept(t + tau * h, x, f, x_event, f_event, tau * h, p)
    return (status if status != 0 else REACHED_EVENT), t + tau * h, partial


def _integrate(x0: _Array, p: _Params, settings: _Array, memory: _Array, x_event: _Array, record_t: _Array,
               record_x: _Array) -> tuple[int, float, int, float, int]:
    """The integration of one system from x0 (see make_event_integrator)."""
    t_max, rtol, atol = settings[T_MAX], settings[RTOL], settings[ATOL]
    fixed_dt, record_dt = settings[FIXED_DT], settings[RECORD_DT]
    fixed = fixed_dt > 0.0
    K, q, F, x, f, x_new, f_new, tmp = _views(memory, x0.size)
    status, n_record, g_prev = _start(x0, p, memory, record_dt, record_t, record_x)
    n_rhs, integral, t = 1, 0.0, 0.0
    if status != 0:
        return status, 0.0, n_rhs, 0.0, n_record
    h = fixed_dt if fixed else min(settings[INITIAL_STEP], settings[MAX_STEP])
    while True:
        if (t + h > t_max + 1e-12) if fixed else (t >= t_max - 1e-12):
            return NO_EVENT, t, n_rhs, integral, n_record
        if not fixed:
            h = _limit_step(x, f, p, min(h, settings[MAX_STEP], t_max - t))
        status, h, err, count, q_new, rejected = _attempt(x, f, h, p, K, q, x_new, f_new, fixed, rtol, atol, tmp)
        n_rhs += count
        if status != 0:
            return status, t, n_rhs, integral, n_record
        step_integral = _step_integral(q, h, fixed)
        g_new, armed = _event(x_new, p)
        crossed = armed and g_prev > 0.0 and g_new <= 0.0
        if crossed or record_dt > 0.0:
            status = _dense_rows(x, f, x_new, f_new, h, p, K, q, fixed, F, tmp)
            n_rhs += 0 if fixed else N_STAGES_EXTENDED - N_STAGES - 1
            if status != 0:
                return status, t, n_rhs, integral, n_record
        if crossed:
            status, t_event, partial = _finish_at_event(F, x, f, t, h, g_prev, g_new, p, q, q_new, step_integral,
                                                        fixed, x_event, f_new)
            n_record = _record(F, x, t, h, t_event, record_dt, record_t, record_x, n_record, tmp)
            n_record = _append(t_event, x_event, record_dt, record_t, record_x, n_record)
            return status, t_event, n_rhs + 1, integral + partial, n_record
        if record_dt > 0.0:
            n_record = _record(F, x, t, h, t + h, record_dt, record_t, record_x, n_record, tmp)
            if not fixed:  # the dense output's stages came after x_new's evaluation
                _rhs(x_new, p, f_new)
                n_rhs += 1
        integral += step_integral
        status = _accept(t + h, x, f, x_new, f_new, h, p)
        if status != 0:  # the point that failed closes the record
            return status, t + h, n_rhs, integral, _append(t + h, x_new, record_dt, record_t, record_x, n_record)
        t += h
        copy_into(x, x_new)
        copy_into(f, f_new)
        q[0], g_prev = q_new, g_new
        if not fixed:  # no growth right after a rejection (SciPy's rule)
            h *= min(1.0, _step_factor(err)) if rejected else _step_factor(err)


_PARTS = (_tableau_stages, _stages_dop853, _stages_rk4, _dense_rows, _locate, _attempt, _start, _finish_at_event)


def make_event_integrator(rhs: _Rhs, event: _Event, accept: _Accept, limit_step: _LimitStep, name: str,
                          signature: Any = None, native: bool = False, cost: float = 1.0) -> _Integrate:
    """The compiled integrator of one system (see the module docstring), a kernel named
    ``name`` (unique among the integrators: it names its cache entry). ``signature``,
    ``native`` and ``cost`` make it an entry kernel (``_jit.jit``); its parts are inlined into it.

    Returns ``integrate(x0, p, settings, memory, x_event, record_t, record_x)`` ->
    ``(status, t_end, n_rhs, integral, n_record)``: ``status`` REACHED_EVENT with the event
    state in ``x_event`` at time ``t_end``, or the code that stopped it (at ``t_end``);
    ``integral`` of the integrand up to ``t_end``; ``n_record`` samples written to
    ``record_t`` / ``record_x`` (their length bounds the recording). ``memory`` holds
    :func:`memory_size` floats of work memory and must outlive the call.
    """
    namespace = dict(globals(), _rhs=rhs, _event=event, _accept=accept, _limit_step=limit_step)

    def copy(template: Callable[..., Any], qualname: str) -> Callable[..., Any]:
        function = types.FunctionType(template.__code__, namespace, qualname)
        function.__qualname__, function.__doc__ = qualname, template.__doc__
        return function

    for part in _PARTS:
        namespace[part.__name__] = jit(inline=True)(copy(part, f"{name}.{part.__name__}"))
    return cast(_Integrate, jit(signature=signature, native=native, cost=cost)(copy(_integrate, name)))
