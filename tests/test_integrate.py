"""The event integrator (``hybrid/integrate.py``) on toy ODEs, against closed forms and
``scipy.integrate.solve_ivp`` (DOP853 with events), the independent oracle.

* a harmonic oscillator ``x'' = -x`` from (1, 0): its position crosses zero downward at pi/2,
  with velocity -1; the integral of x^2 up to there is pi/4;
* a falling mass ``z'' = -g`` from height h: it hits the ground at sqrt(2 h / g) with speed
  sqrt(2 g h) (a quadratic: DOP853 is exact up to rounding);
* an event that is not armed does not stop the integration; a stop code of ``accept`` and
  ``t_max`` are results; ``limit_step`` shortens the steps; fixed-step RK4 converges at
  order 4; the recorded dense output follows the closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asym_biped_env._jit import jit
from asym_biped_env.hybrid.integrate import (
    INITIAL_STEP,
    MAX_STEP,
    N_SETTINGS,
    NO_EVENT,
    REACHED_EVENT,
    SETTINGS,
    _views,
    make_event_integrator,
    memory_size,
)

G = 9.81


@jit
def oscillator_rhs(x, p, f):
    f[0] = x[1]
    f[1] = -p[0] * x[0]
    return 0, x[0] * x[0]


@jit
def falling_rhs(x, p, f):
    f[0] = x[1]
    f[1] = -p[0]
    return 0, 0.0


@jit
def position_event(x, p):
    """g = x[0], armed once p[1] <= x[1] (p[1] = -inf: always)."""
    return x[0], x[1] >= p[1]


@jit
def accept_all(t, x_prev, f_prev, x, f, h, p):
    """Counts accepted points in p[2]; stops with code 99 once p[3] points were seen."""
    p[2] += 1.0
    return 99 if p[2] >= p[3] else 0


@jit
def no_limit(x, f, p, h):
    return h


@jit
def limit_to_quarter(x, f, p, h):
    return min(h, 0.25 * p[4])


oscillator = make_event_integrator(oscillator_rhs, position_event, accept_all, no_limit, "oscillator")
falling = make_event_integrator(falling_rhs, position_event, accept_all, no_limit, "falling")
oscillator_short_steps = make_event_integrator(oscillator_rhs, position_event, accept_all, limit_to_quarter,
                                               "oscillator_short_steps")


def settings(t_max=10.0, rtol=1e-10, atol=1e-12, initial_step=0.1, max_step=1.0, fixed_dt=0.0, record_dt=0.0):
    values = dict(t_max=t_max, rtol=rtol, atol=atol, initial_step=initial_step, max_step=max_step,
                  fixed_dt=fixed_dt, record_dt=record_dt)
    return np.array([values[name] for name in SETTINGS])


def params(k=1.0, armed_from=-np.inf, stop_after=np.inf, step=1.0):
    return np.array([k, armed_from, 0.0, stop_after, step])


def run(integrator, x0, p, s, n_record=0):
    x_event = np.zeros(2)
    record_t, record_x = np.zeros(n_record), np.zeros((n_record, 2))
    memory = np.full(memory_size(2), np.nan)  # the integrator must not read memory it did not write
    status, t, n_rhs, integral, n_rec = integrator(np.array(x0, dtype=float), p, s, memory, x_event, record_t,
                                                   record_x)
    return status, t, x_event, n_rhs, integral, record_t[:n_rec], record_x[:n_rec]


def test_memory_size_is_what_the_integrators_views_cut():
    """The work arrays tile memory_size(d) floats exactly: in order, without gaps, ending at its
    end (an undersized memory would be written past its end by the compiled kernels)."""
    d = 3
    memory = np.arange(memory_size(d), dtype=float)
    views = _views(memory, d)
    assert [int(v.flat[0]) for v in views[1:]] == [int(v.flat[-1]) + 1 for v in views[:-1]]
    assert views[0].flat[0] == 0 and views[-1].flat[-1] == memory.size - 1
    assert sum(v.size for v in views) == memory.size


def test_settings_table_is_complete():
    assert len(SETTINGS) == N_SETTINGS and SETTINGS[INITIAL_STEP] == "initial_step"
    assert SETTINGS[MAX_STEP] == "max_step"


def test_oscillator_crosses_zero_at_half_pi():
    status, t, x, n_rhs, integral, _, _ = run(oscillator, [1.0, 0.0], params(), settings())
    assert status == REACHED_EVENT
    assert abs(t - math.pi / 2) < 1e-10  # measured 4e-12 at rtol 1e-10
    np.testing.assert_allclose(x, [0.0, -1.0], atol=1e-10)
    assert abs(integral - math.pi / 4) < 1e-9  # the step's quadrature of x^2
    assert n_rhs > 12


def test_oscillator_event_matches_solve_ivp():
    def event(t, y):
        return y[0]
    event.terminal, event.direction = True, -1
    ref = solve_ivp(lambda t, y: [y[1], -4.0 * y[0]], (0.0, 10.0), [0.3, 1.2], method="DOP853", rtol=1e-12,
                    atol=1e-14, events=event)
    status, t, x, *_ = run(oscillator, [0.3, 1.2], params(k=4.0), settings())
    assert status == REACHED_EVENT
    assert abs(t - ref.t_events[0][0]) < 1e-10
    np.testing.assert_allclose(x, ref.y_events[0][0], atol=1e-9)


def test_falling_mass_hits_the_ground_exactly():
    h = 2.0
    status, t, x, *_ = run(falling, [h, 0.0], params(k=G), settings(max_step=0.05))
    assert status == REACHED_EVENT
    assert abs(t - math.sqrt(2 * h / G)) < 1e-13
    np.testing.assert_allclose(x, [0.0, -math.sqrt(2 * G * h)], atol=1e-12)


def test_unarmed_event_does_not_stop():
    # The oscillator first crosses zero downward at pi/2 with velocity -1; armed only for
    # velocity >= -0.5 it must go round to the next downward crossing, at 5 pi / 2, where
    # the velocity is -1 again: that one is not armed either, so t_max ends it.
    status, t, *_ = run(oscillator, [1.0, 0.0], params(armed_from=-0.5), settings(t_max=9.0))
    assert status == NO_EVENT
    assert abs(t - 9.0) < 1e-12


def test_accept_code_stops_the_integration():
    p = params(stop_after=3)
    status, t, *_ = run(oscillator, [1.0, 0.0], p, settings(initial_step=0.1, max_step=0.1))
    assert status == 99
    assert p[2] == 3  # the initial point and two accepted steps
    assert 0.0 < t <= 0.2 + 1e-12


def test_limit_step_shortens_every_step():
    long = params()
    short = params(step=0.04)
    run(oscillator, [1.0, 0.0], long, settings())
    status, t, *_ = run(oscillator_short_steps, [1.0, 0.0], short, settings())
    assert status == REACHED_EVENT and abs(t - math.pi / 2) < 1e-10
    assert short[2] >= math.pi / 2 / 0.01 - 1  # steps of at most 0.01
    assert long[2] < short[2] / 4


@pytest.mark.parametrize("dt", [0.02, 0.01])
def test_rk4_converges_at_order_four(dt):
    errors = []
    for h in (dt, dt / 2):
        status, t, *_ = run(oscillator, [1.0, 0.0], params(), settings(fixed_dt=h))
        assert status == REACHED_EVENT
        errors.append(abs(t - math.pi / 2))
    # The event time's error falls as h^4 (ratio 16), give or take the Hermite location.
    assert 8.0 < errors[0] / errors[1] < 40.0, errors


def test_recorded_dense_output_follows_the_solution():
    status, t, x, _, _, rec_t, rec_x = run(oscillator, [1.0, 0.0], params(), settings(record_dt=0.01),
                                           n_record=200)
    assert status == REACHED_EVENT
    assert len(rec_t) == int(t / 0.01) + 2  # the grid up to the event, then the event point
    np.testing.assert_allclose(rec_t[:-1], 0.01 * np.arange(len(rec_t) - 1), atol=1e-15)
    np.testing.assert_allclose(rec_x[:, 0], np.cos(rec_t), atol=1e-9)
    np.testing.assert_allclose(rec_x[:, 1], -np.sin(rec_t), atol=1e-9)
    np.testing.assert_array_equal(rec_x[-1], x)
