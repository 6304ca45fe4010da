"""Tests of one walking step: h_c / h_s, hybrid invariance, the HZD and full-order
integrators, StepResult, and every failure reason (paper Eq. 7, 18, 23-25, 28).

Oracles independent of the implementation:

* a zero-dynamics reference integrated here with ``scipy.integrate.solve_ivp`` (DOP853,
  rtol 1e-11). Its right-hand side does not use the library's Lambda / kappa reduction: it
  solves the full 8-DOF dynamics with the six outputs held at zero, the torques acting as
  Lagrange multipliers, ``[D, -B; J, 0] [ddq; u] = [-H; phi'' dtheta^2]``;
* finite differences in time of the outputs along the post-impact velocity (dy = 0);
* the published conditions of Eq. (24) for h_s;
* the reference orbit's own figures (step times 0.399 / 0.376 s, step lengths
  0.156 / 0.212 m, peak friction ratio 0.60 right after impact, clearance about 6 mm);
* for every failure, the physical quantity behind it is re-evaluated from the recorded
  trajectory with the model (not read back from the step's own bookkeeping).

The gait is the reference orbit of ``tests/data/reference_orbit.json`` with the actuated
outputs. Its peak friction ratio is 0.603, so the nominal steps use ``mu = 0.7``.
"""

from __future__ import annotations

import pathlib
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asym_biped_env.constraints.outputs import PAPER_C1, PAPER_C2
from asym_biped_env.constraints.virtual import (
    OFF_ORBIT_RULES,
    RollProfile,
    StepConstraint,
    hs_profile,
    theta_of,
)
from asym_biped_env.gait import gait_from_reference_orbit
from asym_biped_env.hybrid import step as step_module
from asym_biped_env.hybrid.step import (
    FAILURE_REASONS,
    MODES,
    StepOptions,
    section_coordinates,
    simulate_step,
    simulate_steps,
)
from asym_biped_env.model import Stance
from asym_biped_env.motion import MotionGains
from asym_biped_env.poincare import phase_map, pre_impact_state

LEFT, RIGHT = Stance.LEFT, Stance.RIGHT
STANCES = [LEFT, RIGHT]
STANCE_IDS = ["left", "right"]
ORBIT_PATH = pathlib.Path(__file__).resolve().parent / "data" / "reference_orbit.json"
MU = 0.7  # the reference orbit's peak friction ratio is 0.6028 (right after impact)
NOMINAL = StepOptions(friction_coefficient=MU)

# The reference orbit's figures (reference_orbit.json; docs/conventions.md, "Orbits in the
# repository").
STEP_TIME = {LEFT: 0.3994, RIGHT: 0.3755}  # s
STEP_LENGTH = {LEFT: 0.156, RIGHT: 0.212}  # m
# Figures of the nominal steps measured at the time of writing (default adaptive integrator).
MIN_NORMAL_FORCE = {LEFT: 24.1300, RIGHT: 47.1960}  # N, at the impacts (24.130047 / 47.196044)
PEAK_TORQUE = {LEFT: 10.727, RIGHT: 7.853}  # N m, on the accepted points (10.72710 / 7.85323)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def gait():
    if not ORBIT_PATH.is_file():
        pytest.skip(f"reference orbit not found at {ORBIT_PATH}")
    return gait_from_reference_orbit(ORBIT_PATH)


@pytest.fixture(scope="module")
def model(gait):
    return gait.model


@pytest.fixture(scope="module")
def post_impact(gait, model):
    """Stance -> (q+, dq+): the impact of the nominal pre-impact state of the other phase."""
    out = {}
    for stance in STANCES:
        prev = stance.other
        imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
        assert imp.stance_plus == stance
        out[stance] = (imp.q_plus, imp.dq_plus)
    return out


@pytest.fixture(scope="module")
def nominal(gait, model, post_impact):
    """Stance -> the recorded nominal HZD step (default dt), computed on first use."""
    cache = {}

    def get(stance):
        if stance not in cache:
            q, dq = post_impact[stance]
            cache[stance] = simulate_step(model, gait.phase(stance), q, dq,
                                          options=replace(NOMINAL, record=True))
        return cache[stance]

    return get


def smooth_roll():
    """Any smooth q2*(theta): hybrid invariance holds for every roll profile."""
    theta = np.linspace(-0.5, 0.5, 11)
    return RollProfile(theta, 0.01 + 0.03 * np.sin(3.0 * theta))


@pytest.fixture(scope="module")
def gaits(gait):
    """The orbit with three output selections (the heuristic ones need q2*(theta))."""
    rolls = {LEFT: smooth_roll(), RIGHT: smooth_roll()}
    return {
        "actuated": gait,
        "walking_com": gait.with_outputs("walking_com", rolls),
        "paper": gait.with_outputs((PAPER_C1, PAPER_C2), rolls),
    }


# ------------------------------------------------- zero-dynamics reference
def manifold_point(constraint, xi):
    """(q, dq) on the step's constraint surface at xi = (theta, q2, dtheta, dq2), written
    from Eq. (11) and the definition q_a + N q2 = phi(theta) (not from manifold_state)."""
    theta, q2, dtheta, dq2 = xi
    phi, dphi, _ = constraint.phi(np.array([theta]))
    N = constraint.phase.outputs.N
    qa = phi[0] - N * q2
    dqa = dphi[0] * dtheta - N * dq2
    q = np.concatenate([[-theta - 0.5 * qa[0], q2], qa])
    dq = np.concatenate([[-dtheta - 0.5 * dqa[0], dq2], dqa])
    return q, dq


def zero_dynamics_rhs(model, constraint, stance):
    """d/dt (theta, q2, dtheta, dq2) with the outputs held at zero by the torques."""
    B = model.actuation_matrix
    N = constraint.phase.outputs.N

    def rhs(t, xi):
        q, dq = manifold_point(constraint, xi)
        _, dphi, ddphi = constraint.phi(np.array([xi[0]]))
        D, H = model.dynamics(q, dq, stance)
        # ytil = q_a + N q2 - phi(theta(q)); dtheta/dq1 = -1, dtheta/dq3 = -1/2.
        J = np.zeros((6, 8))
        J[:, 2:] = np.eye(6)
        J[:, 1] = N
        J[:, 0] += dphi[0]
        J[:, 2] += 0.5 * dphi[0]
        kkt = np.zeros((14, 14))
        kkt[:8, :8] = D
        kkt[:8, 8:] = -B
        kkt[8:, :8] = J
        rhs_vec = np.concatenate([-H, ddphi[0] * xi[2] ** 2])  # J ddq - phi'' dtheta^2 = 0
        ddq = np.linalg.solve(kkt, rhs_vec)[:8]
        return [xi[2], xi[3], -ddq[0] - 0.5 * ddq[2], ddq[1]]

    return rhs


def touchdown_event(model, constraint, stance, guard_fraction=0.5):
    phase = constraint.phase

    def event(t, xi):
        s = (xi[0] - phase.theta_ini) / (phase.theta_f - phase.theta_ini)
        if s < guard_fraction:
            return 1.0
        q, _ = manifold_point(constraint, xi)
        return model.swing_foot_position(q, stance)[2]

    event.terminal = True
    event.direction = -1
    return event


def reference_step(model, phase, q_plus, dq_plus, rule="hc"):
    """x^- and the step time by DOP853 at rtol 1e-11 on the zero dynamics."""
    constraint = StepConstraint.from_post_impact(phase, q_plus[None], dq_plus[None], rule=rule)
    xi0 = [theta_of(q_plus), q_plus[1], -dq_plus[0] - 0.5 * dq_plus[2], dq_plus[1]]
    sol = solve_ivp(zero_dynamics_rhs(model, constraint, phase.stance), (0.0, 1.0), xi0, method="DOP853",
                    rtol=1e-11, atol=1e-12, events=touchdown_event(model, constraint, phase.stance))
    assert sol.status == 1 and len(sol.t_events[0]) == 1, sol.message
    q, dq = manifold_point(constraint, sol.y_events[0][0])
    return q, dq, float(sol.t_events[0][0])


def nominal_surface(phase):
    """The phase's nominal constraints (no h_c, no h_s) as a one-robot StepConstraint."""
    zeros = np.zeros((1, 6))
    return StepConstraint(phase, zeros, phase.alpha, np.asarray(phase.theta_ini), np.full(1, -np.inf),
                          zeros, zeros, np.ones(1))


# --------------------------------------------------------------- h_s (Eq. 24)
@pytest.mark.parametrize("theta_ini, theta_f", [(-0.208133, 0.153005), (-0.133966, 0.181616), (0.1, 0.9)],
                         ids=["left", "right", "positive"])
def test_hs_profile_conditions(rng, theta_ini, theta_f):
    beta = rng.normal(scale=0.3, size=6)
    mid = 0.5 * theta_ini + 0.5 * theta_f
    zero_at = 0.1 * theta_ini + 0.9 * theta_f
    v, d1, _ = hs_profile(np.array([theta_ini, mid, zero_at]), np.tile(beta, (3, 1)), theta_ini, theta_f)
    np.testing.assert_allclose(v[0], 0.5 * beta, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(v[1], beta, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(v[2], 0.0, atol=1e-14)
    np.testing.assert_allclose(d1[2], 0.0, atol=5e-14)  # measured 5.8e-15
    # zero after 0.1 theta_ini + 0.9 theta_f, with all derivatives
    after = np.linspace(zero_at + 1e-9, theta_f + 0.2, 7)
    va, da, dda = hs_profile(after, np.tile(beta, (7, 1)), theta_ini, theta_f)
    assert np.all(va == 0.0) and np.all(da == 0.0) and np.all(dda == 0.0)
    # beta = 0 gives zero everywhere
    thetas = np.linspace(theta_ini - 0.1, theta_f + 0.1, 15)
    for arr in hs_profile(thetas, np.zeros((15, 6)), theta_ini, theta_f):
        assert np.all(arr == 0.0)


def test_hs_profile_is_a_cubic_with_consistent_derivatives(rng):
    theta_ini, theta_f = -0.2, 0.15
    beta = rng.normal(scale=0.3, size=6)
    zero_at = 0.1 * theta_ini + 0.9 * theta_f
    th = np.linspace(theta_ini, zero_at - 0.02, 9)
    v, d1, d2 = hs_profile(th, np.tile(beta, (9, 1)), theta_ini, theta_f)
    h = 1e-5
    vp, _, _ = hs_profile(th + h, np.tile(beta, (9, 1)), theta_ini, theta_f)
    vm, _, _ = hs_profile(th - h, np.tile(beta, (9, 1)), theta_ini, theta_f)
    # measured 1.1e-8 (|d1| up to 9.8) and 2.5e-6 (|d2| up to 137): the differences' error
    np.testing.assert_allclose(d1, (vp - vm) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(d2, (vp - 2 * v + vm) / h**2, rtol=0, atol=3e-5)
    # a cubic: the four conditions determine it, so compare with the interpolant solved here
    t0, tm, t9 = theta_ini, 0.5 * (theta_ini + theta_f), zero_at
    A = np.array([[1, t0, t0**2, t0**3], [1, tm, tm**2, tm**3], [1, t9, t9**2, t9**3], [0, 1, 2 * t9, 3 * t9**2]])
    for j in range(6):
        c = np.linalg.solve(A, [0.5 * beta[j], beta[j], 0.0, 0.0])
        np.testing.assert_allclose(v[:, j], np.polyval(c[::-1], th), rtol=0, atol=5e-15)  # measured 3.1e-16


# ---------------------------------------------------------- hybrid invariance
@pytest.mark.parametrize("outputs", ["actuated", "walking_com", "paper"])
@pytest.mark.parametrize("rule", OFF_ORBIT_RULES)
@pytest.mark.parametrize("with_beta", [False, True], ids=["beta0", "beta_random"])
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_post_impact_state_is_on_the_manifold(gaits, post_impact, rng, outputs, rule, with_beta, stance):
    g = gaits[outputs]
    phase = g.phase(stance)
    assert phase.outputs.uses_roll == (outputs != "actuated")
    q, dq = (a[None] for a in post_impact[stance])
    beta = rng.normal(scale=0.1, size=(1, 6)) if with_beta else np.zeros((1, 6))
    c = StepConstraint.from_post_impact(phase, q, dq, beta, rule=rule)
    y, dy, _, _ = c.outputs(q, dq)
    # measured over the 48 cases: |y| 2.2e-16, |dy| 5.3e-15, the FD slope below 2.1e-7, the
    # chart 2.2e-16 (q) and 4.8e-15 (dq), phi(theta_f) 2.0e-14
    assert np.max(np.abs(y)) < 1e-14, y
    assert np.max(np.abs(dy)) < 1e-13, dy

    # Independent of the library's dy: y along the post-impact velocity is O(h^2). One-sided
    # (second-order forward stencil), because h_c is defined from theta+ on only.
    h = 1e-5
    y_1, _, _, _ = c.outputs(q + h * dq, dq)
    y_2, _, _, _ = c.outputs(q + 2 * h * dq, dq)
    assert np.max(np.abs((4 * y_1 - y_2) / (2 * h))) < 1e-6

    # The manifold chart reproduces the post-impact state.
    xi = np.array([[theta_of(q[0]), q[0, 1], -dq[0, 0] - 0.5 * dq[0, 2], dq[0, 1]]])
    qm, dqm, _, _ = c.manifold_state(xi)
    np.testing.assert_allclose(qm, q, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dqm, dq, rtol=0, atol=1e-13)

    # h_c and h_s have vanished by theta_f: the step ends on the nominal target alpha_M + N q2*.
    phi_f, _, _ = c.phi(np.array([phase.theta_f]))
    target = phase.alpha[-1].copy()
    if phase.outputs.uses_roll:
        target = target + phase.outputs.N * phase.roll(phase.theta_f)[0]
    np.testing.assert_allclose(phi_f[0], target, rtol=0, atol=2e-13)


@pytest.mark.parametrize("rule", OFF_ORBIT_RULES)
def test_phi_derivatives_match_finite_differences(gait, post_impact, rng, rule):
    phase = gait.phase(LEFT)
    q, dq = (a[None] for a in post_impact[LEFT])
    c = StepConstraint.from_post_impact(phase, q, dq, rng.normal(scale=0.1, size=(1, 6)), rule=rule)
    h = 1e-5
    # avoid the kinks of h_c / h_s ends, where the second derivative jumps
    for theta in np.linspace(phase.theta_ini + 0.01, phase.theta_f - 0.01, 9):
        v, d1, d2 = c.phi(np.array([theta]))
        vp, _, _ = c.phi(np.array([theta + h]))
        vm, _, _ = c.phi(np.array([theta - h]))
        # measured 1.1e-7 on d1 (|d1| up to 23) and 5.1e-3 on d2 (|d2| up to 440; the worst at
        # one theta of the h_c rule, 1e-5 to 1e-4 elsewhere): no rtol, which would add up to 4
        np.testing.assert_allclose(d1, (vp - vm) / (2 * h), rtol=0, atol=1e-6)
        np.testing.assert_allclose(d2, (vp - 2 * v + vm) / h**2, rtol=0, atol=2e-2)


def test_bezier_rule_changes_only_the_first_two_coefficients(gait, post_impact):
    phase = gait.phase(LEFT)
    q, dq = (a[None] for a in post_impact[LEFT])
    c = StepConstraint.from_post_impact(phase, q, dq, rule="bezier")
    np.testing.assert_array_equal(c.alpha[0, 2:], phase.alpha[2:])
    np.testing.assert_allclose(np.asarray(c.theta_ini).reshape(-1), theta_of(q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.alpha[0, 0], q[0, 2:], rtol=0, atol=1e-15)  # measured 0 (exact)


def test_phase_map_with_zero_beta_is_the_unparametrised_map(gait):
    """Eq. (28): P_beta(z, 0) = P(z), exactly."""
    z = np.stack([gait.z_star(RIGHT), gait.z_star(RIGHT) + np.array([0.002, -0.01, 0.02])])
    plain = phase_map(gait, LEFT, z, options=NOMINAL)
    zero = phase_map(gait, LEFT, z, beta=np.zeros((2, 6)), options=NOMINAL)
    assert plain.failure == [None, None] and zero.failure == [None, None]
    np.testing.assert_array_equal(zero.z, plain.z)
    np.testing.assert_array_equal(zero.q_minus, plain.q_minus)
    np.testing.assert_array_equal(zero.step_time, plain.step_time)


# ------------------------------------------------------ integrators vs oracles
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_hzd_step_matches_tight_reference(gait, model, post_impact, stance):
    """Fixed-step RK4 at dt = 2.5 ms against DOP853 (rtol 1e-11). Measured: q 2.4e-9 / 1.2e-8,
    dq 3.7e-7 / 8.6e-7, step time 7.6e-9 / 9.0e-9 (left / right), so the bound 1e-6 has
    little margin on dq. The reference's touch-down height: 1.7e-16 m.

    (RK4 is no longer the default: ``StepOptions.dt`` None is the adaptive DOP853, which the
    ``nominal`` fixture runs and test_adaptive_step_matches_tight_reference checks.)"""
    q_plus, dq_plus = post_impact[stance]
    q_ref, dq_ref, t_ref = reference_step(model, gait.phase(stance), q_plus, dq_plus)
    result = simulate_step(model, gait.phase(stance), q_plus, dq_plus, options=replace(NOMINAL, dt=2.5e-3))
    assert result.failure is None
    err_q = np.max(np.abs(result.q_minus - q_ref))
    err_dq = np.max(np.abs(result.dq_minus - dq_ref))
    assert err_q < 1e-7 and err_dq < 1e-6, (err_q, err_dq)
    assert abs(result.step_time - t_ref) < 1e-7
    assert abs(model.swing_foot_position(q_ref, stance)[2]) < 1e-14


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_adaptive_step_matches_tight_reference(gait, model, post_impact, stance, mode):
    """The default integrator (adaptive DOP853, no recording) against DOP853 at rtol 1e-11;
    full mode with a small epsilon, started on the manifold. Measured (left / right): hzd q
    1.1e-10 / 4.4e-10, dq 1.7e-8 / 3.4e-8, step time 6.4e-11 / 2.8e-10; full q 2.7e-11 /
    5.3e-11, dq 3.2e-9 / 7.8e-9, step time 2.1e-11 / 1.2e-11; touch-down height 4.4e-16 m.

    Its sparse figures against the fixed 2.5 ms RK4 grid, recorded at 1 ms (measured worst
    of the four cases): friction ratio 5.1e-4 (right, full), min clearance 4.1e-5 m, mid
    clearance 5.3e-8 m, peak torque 1.7 % (right, hzd: the peak falls between the adaptive
    steps' points), effort 9.5e-8 (relative)."""
    q_plus, dq_plus = post_impact[stance]
    q_ref, dq_ref, t_ref = reference_step(model, gait.phase(stance), q_plus, dq_plus)
    options = StepOptions(friction_coefficient=MU, gains=MotionGains(epsilon=0.02))
    assert options.adaptive
    result = simulate_step(model, gait.phase(stance), q_plus, dq_plus, mode=mode, options=options)
    assert result.failure is None
    assert np.max(np.abs(result.q_minus - q_ref)) < 5e-9
    assert np.max(np.abs(result.dq_minus - dq_ref)) < 4e-7
    assert abs(result.step_time - t_ref) < 3e-9
    assert abs(model.swing_foot_position(result.q_minus, stance)[2]) < 1e-14
    # the sparse samples still see the figures of the 2.5 ms grid
    fixed = simulate_step(model, gait.phase(stance), q_plus, dq_plus, mode="hzd",
                          options=replace(options, record=True, dt=2.5e-3))
    assert abs(result.max_friction_ratio - fixed.max_friction_ratio) < 5e-3
    assert abs(result.min_clearance - fixed.min_clearance) < 4e-4
    assert abs(result.mid_clearance - fixed.mid_clearance) < 5e-7
    assert abs(result.peak_torque - fixed.peak_torque) < 0.05 * fixed.peak_torque
    assert abs(result.effort - fixed.effort) < 1e-6 * fixed.effort


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_adaptive_step_off_the_orbit_matches_tight_reference(gait, model, post_impact, stance):
    """Perturbed post-impact velocities (a large h_c, whose fade ends with a jump in the third
    derivative of phi) under the default integrator: still within 1e-6 of DOP853 at rtol 1e-11
    (measured 8.2e-8 at worst, in q and dq; step time 2.6e-9)."""
    q_plus, dq_plus = post_impact[stance]
    rng = np.random.default_rng(3)
    for _ in range(3):
        dq = dq_plus + 3e-3 * rng.standard_normal(8)
        q_ref, dq_ref, t_ref = reference_step(model, gait.phase(stance), q_plus, dq)
        r = simulate_step(model, gait.phase(stance), q_plus, dq, options=StepOptions(friction_coefficient=10.0))
        assert r.failure is None, r.failure
        err = max(np.max(np.abs(r.q_minus - q_ref)), np.max(np.abs(r.dq_minus - dq_ref)))
        assert err < 1e-6, err
        assert abs(r.step_time - t_ref) < 3e-8


@pytest.mark.slow
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_hzd_step_error_is_fourth_order_in_dt(gait, model, post_impact, stance):
    q_plus, dq_plus = post_impact[stance]
    q_ref, dq_ref, _ = reference_step(model, gait.phase(stance), q_plus, dq_plus)
    errors = []
    for dt in (5e-3, 2.5e-3):
        r = simulate_step(model, gait.phase(stance), q_plus, dq_plus, options=replace(NOMINAL, dt=dt))
        errors.append(max(np.max(np.abs(r.q_minus - q_ref)), np.max(np.abs(r.dq_minus - dq_ref))))
    # RK4: halving dt divides the error by about 16 (allow 8).
    assert errors[1] < errors[0] / 8, errors


def _full_vs_hzd(gait, model, post_impact, stance):
    q_plus, dq_plus = post_impact[stance]
    options = StepOptions(friction_coefficient=MU, gains=MotionGains(epsilon=0.02))
    full = simulate_step(model, gait.phase(stance), q_plus, dq_plus, mode="full", options=options)
    hzd = simulate_step(model, gait.phase(stance), q_plus, dq_plus, mode="hzd", options=options)
    assert full.failure is None and hzd.failure is None
    # measured (left / right): q 1.2e-10 / 4.5e-10, dq 2.0e-8 / 2.6e-8, step time 8.6e-11 /
    # 2.9e-10, peak torque 0.2 % / 1.6 %
    np.testing.assert_allclose(full.q_minus, hzd.q_minus, rtol=0, atol=5e-9)
    np.testing.assert_allclose(full.dq_minus, hzd.dq_minus, rtol=0, atol=3e-7)
    assert abs(full.step_time - hzd.step_time) < 3e-9
    assert abs(full.peak_torque - hzd.peak_torque) < 0.05 * hzd.peak_torque


@pytest.mark.slow
@pytest.mark.ci_subset
def test_full_order_matches_hzd_left(gait, model, post_impact):
    _full_vs_hzd(gait, model, post_impact, LEFT)


@pytest.mark.slow
def test_full_order_matches_hzd_right(gait, model, post_impact):
    _full_vs_hzd(gait, model, post_impact, RIGHT)


# ------------------------------------------------------------- StepResult
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_nominal_step_result(gait, model, nominal, stance):
    """Measured (left / right): step time 0.399431 / 0.375474 s (the figures 0.3994 / 0.3755
    are rounded to 1e-4), step length 0.156391 / 0.212194 m (figures rounded to 1e-3), min
    clearance 5.98 / 5.84 mm ("about 6 mm"). Against the fixed 2.5 ms RK4 grid the adaptive
    figures differ by: step time 9e-9 s, min normal force 3.3e-6 N, peak torque 0.14 N m
    (right; the peak falls between accepted points)."""
    r = nominal(stance)
    assert r.failure is None and r.ok
    assert r.stance == stance
    assert abs(r.step_time - STEP_TIME[stance]) < 3e-4, r.step_time  # measured 3.1e-5 / 2.6e-5
    assert abs(r.min_clearance - 0.006) < 5e-4, r.min_clearance  # measured 1.6e-5 / 1.6e-4
    assert abs(r.step_length - STEP_LENGTH[stance]) < 1e-3, r.step_length  # measured 3.9e-4 / 1.9e-4
    assert r.min_dtheta > 0
    assert 0.0 < r.max_friction_ratio < MU
    assert abs(r.min_normal_force - MIN_NORMAL_FORCE[stance]) < 1e-4, r.min_normal_force  # measured 4.7e-5
    assert abs(r.peak_torque - PEAK_TORQUE[stance]) < 0.5, r.peak_torque
    # the step ends on the nominal pre-impact state (the file is rounded to 1e-6; dq a little
    # more, because d2q/dtheta2 is large there)
    np.testing.assert_allclose(r.q_minus, gait.q_minus[stance], rtol=0, atol=1e-5)
    np.testing.assert_allclose(r.dq_minus, gait.dq_minus[stance], rtol=0, atol=1e-3)
    np.testing.assert_array_equal(r.z, section_coordinates(r.q_minus, r.dq_minus))
    assert abs(model.swing_foot_position(r.q_minus, stance)[2]) < 1e-14  # measured 4.4e-16
    assert model.swing_foot_velocity(r.q_minus, r.dq_minus, stance)[2] < 0
    # the impact is the model's
    imp = model.impact(r.q_minus, r.dq_minus, stance)
    np.testing.assert_allclose(r.impact.q_plus, imp.q_plus, rtol=0, atol=1e-14)
    np.testing.assert_allclose(r.impact.impulse, imp.impulse, rtol=0, atol=1e-12)
    assert r.impact.impulse[2] > 0 and r.impact.trailing_foot_velocity[2] > 0


def test_left_support_friction_peak_is_right_after_impact(nominal):
    r = nominal(LEFT)
    grf = r.trajectory["grf"]
    ratio = np.hypot(grf[:, 0], grf[:, 1]) / grf[:, 2]
    assert abs(r.max_friction_ratio - 0.6028) < 5e-5  # measured 0.602806 (the figure is rounded to 1e-4)
    assert np.argmax(ratio) < 3


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_recorded_trajectory_is_consistent(gait, model, nominal, stance):
    r = nominal(stance)
    tr = r.trajectory
    t = tr["t"]
    k = len(t)
    assert k > 100
    for key in ("q", "dq", "ddq"):
        assert tr[key].shape == (k, 8), key
    assert tr["u"].shape == (k, 6) and tr["grf"].shape == (k, 3)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    record_dt = StepOptions().record_dt
    np.testing.assert_allclose(np.diff(t[:-1]), record_dt, rtol=0, atol=1e-12)  # the dense-output grid
    assert t[-1] == r.step_time and t[-2] < r.step_time <= t[-2] + record_dt  # then the impact itself
    np.testing.assert_array_equal(tr["q"][-1], r.q_minus)
    # dq is the time derivative of q, ddq of dq (fourth-order central differences on the
    # 1 ms grid; the joint jerk reaches 1e4 rad/s^3 after impact)
    dt = t[1] - t[0]

    def derivative(x):
        x = x[:-1]
        return (-x[4:] + 8 * x[3:-1] - 8 * x[1:-3] + x[:-4]) / (12 * dt)

    np.testing.assert_allclose(derivative(tr["q"]), tr["dq"][2:-3], rtol=0, atol=2e-5)
    np.testing.assert_allclose(derivative(tr["dq"]), tr["ddq"][2:-3], rtol=0, atol=2e-3)
    # Eq. (3) holds with the recorded torques, and the recorded GRF is the model's (measured:
    # residual 5.3e-14, GRF 1.0e-13 N)
    D, H = model.dynamics(tr["q"], tr["dq"], stance)
    residual = np.einsum("kij,kj->ki", D, tr["ddq"]) + H - tr["u"] @ model.actuation_matrix.T
    assert np.max(np.abs(residual)) < 1e-12
    np.testing.assert_allclose(tr["grf"], model.ground_reaction_force(tr["q"], tr["dq"], tr["ddq"], stance),
                               rtol=0, atol=1e-12)
    # The summary figures come from the integrator's accepted points (at most max_step =
    # 15 ms apart, and the impact): the 1 ms samples bound them. The normal force is lowest
    # at the impacts, which both sample; the friction ratio and the torque of right support
    # peak between accepted points (measured: ratio 0.20906 on the samples, 0.20902 at the
    # accepted points; torque 7.99 and 7.85 N m).
    ratio = np.hypot(tr["grf"][:, 0], tr["grf"][:, 1]) / tr["grf"][:, 2]
    assert np.max(ratio) - 1e-4 <= r.max_friction_ratio <= np.max(ratio) + 1e-12
    assert np.min(tr["grf"][:, 2]) - 1e-12 <= r.min_normal_force <= np.min(tr["grf"][:, 2]) + 1e-9
    assert np.max(np.abs(tr["u"])) - 0.2 <= r.peak_torque <= np.max(np.abs(tr["u"])) + 1e-12
    # the outputs stay at zero along the step (HZD; measured |y| 7.1e-15, |dy| 6.5e-14)
    q_plus, dq_plus = tr["q"][:1], tr["dq"][:1]
    c = StepConstraint.from_post_impact(gait.phase(stance), q_plus, dq_plus)
    for i in range(0, k, 20):
        y, dy, _, _ = c.outputs(tr["q"][i:i + 1], tr["dq"][i:i + 1])
        assert np.max(np.abs(y)) < 1e-13 and np.max(np.abs(dy)) < 1e-12


# ------------------------------------------------------------ failure reasons
def _run(gait, model, stance, q, dq, beta=None, mode="hzd", **options):
    options.setdefault("friction_coefficient", MU)
    options.setdefault("record", True)
    return simulate_step(model, gait.phase(stance), q, dq, beta=beta, mode=mode, options=StepOptions(**options))


def _last(result, key):
    return result.trajectory[key][-1]


def _assert_failed(result, reason):
    assert reason in FAILURE_REASONS
    assert result.failure == reason, result.failure
    assert not result.ok
    assert np.all(np.isnan(result.q_minus)) == (reason not in IMPACT_REASONS)


def _rate_below_ground(model, stance, result):
    """(t, swing-foot rate) at the recorded step's last point, if the scuffing check stopped it
    there, below ground at s >= 0.5; else None."""
    tr = result.trajectory
    q, dq = tr["q"][-1:], tr["dq"][-1:]
    if result.failure != step_module.SCUFFING or tr["s"][-1] < 0.5:
        return None
    assert model.swing_foot_position(q, stance)[0, 2] < 0.0
    return tr["t"][-1], model.swing_foot_velocity(q, dq, stance)[0, 2]


def test_touchdown_is_found_when_the_foot_rises_again_by_the_next_point(gait, model, post_impact):
    """The guard is the swing-foot height going from > 0 to <= 0 between two accepted points (as
    solve_ivp's direction=-1). With RK4 steps of 30-90 ms, the first point below ground sometimes
    has the foot rising again; the step must still end at that touchdown, inside that RK4 step
    (a guard that also asked for a descending foot at that point walked on past it)."""
    relaxed = dict(friction_coefficient=1e9, min_normal_force=-1e9)
    rising = 0
    for stance in STANCES:
        for dt in np.arange(0.03, 0.0951, 0.005):
            # never armed: the step goes on until the scuffing check stops it below ground
            unarmed = _run(gait, model, stance, *post_impact[stance], dt=dt, guard_fraction=2.0, record_dt=dt,
                           **relaxed)
            below = _rate_below_ground(model, stance, unarmed)
            if below is None or below[1] <= 0.0:
                continue
            t_below = below[0]
            rising += 1
            armed = simulate_step(model, gait.phase(stance), *post_impact[stance],
                                  options=StepOptions(dt=dt, **relaxed))
            assert armed.failure is None, (stance, dt, armed.failure)
            assert t_below - dt < armed.step_time <= t_below + 1e-12, (stance, dt, armed.step_time, t_below)
    assert rising >= 1  # measured: 4 of the 28 steps (3 left, 1 right)


IMPACT_REASONS = (step_module.IMPACT_IMPULSE, step_module.IMPACT_SLIP, step_module.NO_LIFT_OFF)


def test_failure_no_impact(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], t_max=0.05)
    _assert_failed(r, step_module.NO_IMPACT)
    assert 0.045 <= r.step_time <= 0.05 + 1e-12
    assert r.impact is None


def test_failure_theta_reversal(gait, model, post_impact):
    q, dq = post_impact[LEFT]
    dq_slow = 0.05 * dq  # the robot does not get over the stance foot and falls back
    assert -dq_slow[0] - 0.5 * dq_slow[2] > 0  # theta still increases just after impact
    r = _run(gait, model, LEFT, q, dq_slow)
    _assert_failed(r, step_module.THETA_REVERSAL)
    last = r.trajectory["dq"][-1]
    assert -last[0] - 0.5 * last[2] <= 0


def test_failure_negative_normal_force(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], min_normal_force=1000.0)
    _assert_failed(r, step_module.NEGATIVE_NORMAL_FORCE)
    assert _last(r, "grf")[2] < 1000.0


def test_failure_slip(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], friction_coefficient=0.1)
    _assert_failed(r, step_module.SLIP)
    grf = _last(r, "grf")
    assert grf[2] > 0 and np.hypot(grf[0], grf[1]) > 0.1 * grf[2]


def test_failure_scuffing(gait, model, post_impact):
    """A swing knee bent 0.2 rad less by h_s (beta on q8) drags the foot through the ground
    at about s = 0.3, before the guard is armed."""
    beta = np.zeros(6)
    beta[5] = -0.2
    r = _run(gait, model, LEFT, *post_impact[LEFT], beta=beta)
    _assert_failed(r, step_module.SCUFFING)
    q = _last(r, "q")
    phase = gait.phase(LEFT)
    s = (theta_of(q) - phase.theta_ini) / (phase.theta_f - phase.theta_ini)
    assert model.swing_foot_position(q, LEFT)[2] < -1e-6
    assert s < 0.5


def test_failure_fall(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], fall_height=0.6)
    _assert_failed(r, step_module.FALL)
    hip_z = model.skeleton(_last(r, "q"), LEFT)[2, 2]
    assert 0.3 < hip_z < 0.6  # the hip is about 0.5 m high: below 0.6, above the default 0.3


def test_failure_torque_limit(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], mode="full", torque_limit=0.1)
    _assert_failed(r, step_module.TORQUE_LIMIT)
    assert np.max(np.abs(_last(r, "u"))) > 0.1


def test_failure_singular_decoupling(gait, model, post_impact):
    r = _run(gait, model, LEFT, *post_impact[LEFT], decoupling_tolerance=1e3)
    _assert_failed(r, step_module.SINGULAR_DECOUPLING)
    assert r.min_decoupling_sigma < 1e3


@pytest.mark.parametrize("where", ["q", "dq"])
def test_failure_solver_hzd_nan_state(gait, model, post_impact, where):
    q, dq = (a.copy() for a in post_impact[LEFT])
    (q if where == "q" else dq)[3] = np.nan
    r = _run(gait, model, LEFT, q, dq)  # must not raise
    _assert_failed(r, step_module.SOLVER_FAILURE)


def test_failure_solver_full_nan_state(gait, model, post_impact):
    """A NaN state is a solver failure in full mode too, not a singular decoupling matrix.

    Fails at the time of writing: full mode reports every non-finite evaluation as
    "singular decoupling matrix" (hybrid/step.py, ``reason = SINGULAR_DECOUPLING if
    mode == "full" else SOLVER_FAILURE``), although the decoupling matrix is not singular.
    """
    q, dq = (a.copy() for a in post_impact[LEFT])
    q[3] = np.nan
    r = _run(gait, model, LEFT, q, dq, mode="full")  # must not raise
    assert r.failure in FAILURE_REASONS
    assert r.failure == step_module.SOLVER_FAILURE, r.failure


@pytest.fixture(scope="module")
def impact_cases(gait, model, post_impact):
    """Two perturbed right-support steps in one batch, mu = 0.7.

    * roll rate +0.2 rad/s after impact: the foot lands early (t = 0.27 s), moving fast
      along the walking axis, and the normal impulse is negative (about -0.32 N s);
    * dq1 + 0.1 rad/s (theta rate 0.1 lower): a slow touch-down whose impulse ratio is
      about 1.2, while the in-step friction ratio stays about 0.23.
    """
    q, dq = post_impact[RIGHT]
    Q = np.stack([q, q])
    DQ = np.stack([dq, dq])
    DQ[0, 1] += 0.2
    DQ[1, 0] += 0.1
    return simulate_steps(model, gait.phase(RIGHT), Q, DQ, options=NOMINAL)


def _impulse_ratio(impulse):
    return np.hypot(impulse[..., 0], impulse[..., 1]) / impulse[..., 2]


def test_failure_non_positive_impact_impulse(model, impact_cases):
    r = impact_cases
    assert r.failure[0] == step_module.IMPACT_IMPULSE
    qm, dqm = r.q_minus[0], r.dq_minus[0]
    assert abs(model.swing_foot_position(qm, RIGHT)[2]) < 1e-9
    assert model.swing_foot_velocity(qm, dqm, RIGHT)[2] < 0  # a real touch-down
    imp = model.impact(qm, dqm, RIGHT)
    assert imp.impulse[2] < -0.1
    assert r.max_friction_ratio[0] < MU and r.min_normal_force[0] > 0  # the step itself was valid


def test_failure_impact_slip(model, impact_cases):
    r = impact_cases
    assert r.failure[1] == step_module.IMPACT_SLIP
    imp = model.impact(r.q_minus[1], r.dq_minus[1], RIGHT)
    assert imp.impulse[2] > 0
    assert r.max_friction_ratio[1] < MU < _impulse_ratio(imp.impulse)
    assert imp.trailing_foot_velocity[2] > 0  # it is the cone, not the lift-off


def test_failure_no_lift_off(gait, model):
    """A touch-down at mid-step with a large roll rate, z = (0.065, 0.65, 2.25): the new
    impulse is positive and inside a cone mu = 3, but the trailing foot is pushed into the
    ground (about -8 mm/s). The step is entered 20 ms before touch-down, from a state on the
    nominal constraint surface found by integrating the zero dynamics backward (foot 9 mm up).
    """
    phase = gait.phase(RIGHT)
    z = np.array([0.065, 0.65, 2.25])
    q_m, _, height = pre_impact_state(model, phase, z)
    assert abs(height[0]) < 1e-12
    surface = nominal_surface(phase)
    xi_m = [theta_of(q_m[0]), q_m[0, 1], z[1], z[2]]
    back = solve_ivp(zero_dynamics_rhs(model, surface, RIGHT), (0.0, -0.02), xi_m, method="DOP853",
                     rtol=1e-11, atol=1e-12)
    q0, dq0 = manifold_point(surface, back.y[:, -1])
    assert model.swing_foot_position(q0, RIGHT)[2] > 0.005
    s0 = (back.y[0, -1] - phase.theta_ini) / (phase.theta_f - phase.theta_ini)
    assert 0.5 < s0 < 0.6
    r = _run(gait, model, RIGHT, q0, dq0, friction_coefficient=3.0, record=False)
    _assert_failed(r, step_module.NO_LIFT_OFF)
    np.testing.assert_allclose(r.z, z, rtol=0, atol=1e-10)  # measured 9.3e-12
    imp = model.impact(r.q_minus, r.dq_minus, RIGHT)
    assert imp.impulse[2] > 0 and _impulse_ratio(imp.impulse) < 3.0
    assert imp.trailing_foot_velocity[2] < -1e-3
    assert r.max_friction_ratio < 3.0 and r.min_normal_force > 0


def test_every_failure_reason_has_a_test():
    tested = {
        step_module.NO_IMPACT, step_module.THETA_REVERSAL, step_module.NEGATIVE_NORMAL_FORCE, step_module.SLIP,
        step_module.SCUFFING, step_module.FALL, step_module.TORQUE_LIMIT, step_module.SINGULAR_DECOUPLING,
        step_module.SOLVER_FAILURE, step_module.IMPACT_IMPULSE, step_module.IMPACT_SLIP, step_module.NO_LIFT_OFF,
    }
    assert set(FAILURE_REASONS) == tested
    assert len(FAILURE_REASONS) == len(set(FAILURE_REASONS))


# ------------------------------------------------------------------ bad input
def test_bad_mode_raises(gait, model, post_impact):
    with pytest.raises(ValueError) as info:  # noqa: PT011 - the message is checked below
        simulate_step(model, gait.phase(LEFT), *post_impact[LEFT], mode="bogus")
    for mode in MODES:
        assert mode in str(info.value)


@pytest.mark.parametrize("q_shape, dq_shape", [((7,), (7,)), ((8,), (7,)), ((2, 8), (2, 8))],
                         ids=["short", "mismatch", "batch"])
def test_bad_state_shape_raises(gait, model, q_shape, dq_shape):
    with pytest.raises(ValueError, match="shape"):
        simulate_step(model, gait.phase(LEFT), np.zeros(q_shape), np.zeros(dq_shape))


def test_bad_batch_shape_raises(gait, model):
    with pytest.raises(ValueError, match="shape"):
        simulate_steps(model, gait.phase(LEFT), np.zeros((3, 8)), np.zeros((2, 8)))
    with pytest.raises(ValueError, match="single robot"):
        simulate_steps(model, gait.phase(LEFT), np.zeros((2, 8)), np.zeros((2, 8)),
                       options=StepOptions(record=True))


@pytest.mark.parametrize("beta", [np.full(6, np.nan), np.array([0, 0, np.inf, 0, 0, 0.0]), np.zeros(5)],
                         ids=["nan", "inf", "short"])
def test_bad_beta_raises(gait, model, post_impact, beta):
    with pytest.raises(ValueError, match="beta"):
        simulate_step(model, gait.phase(LEFT), *post_impact[LEFT], beta=beta)


@pytest.mark.parametrize("field, value", [("dt", -1.0), ("dt", 0.0), ("dt", 0.5), ("dt", np.nan),
                                          ("t_max", 0.0), ("friction_coefficient", -0.1),
                                          ("fall_height", np.inf), ("guard_fraction", 0.0),
                                          ("torque_limit", -1.0), ("hc_fraction", 0.0)])
def test_bad_options_raise(field, value):
    with pytest.raises(ValueError, match=field):
        StepOptions(**{field: value})
