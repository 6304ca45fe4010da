"""Tests of the restricted Poincare maps (paper Eq. 20-22, 27-29).

Oracles:

* ``tests/data/reference_orbit.json``, a period-2 orbit found in an independent
  implementation, with its Poincare Jacobian on the chart (q2, dtheta, dq2) at the end of
  right support under its off-orbit rule ("bezier": alpha_0, alpha_1 and theta_ini
  recomputed after impact): eigenvalues 5.745, 0.664, 0.092. The file is rounded to 1e-6.
* central differences of the composed return map against A = A_2 A_1 (Eq. 22);
* convergence of the finite-difference Jacobians under step halving;
* the nominal surface written out here (de Casteljau) for the pre-impact state.

Measured at the time of writing: rho = 5.7462 ("bezier"), 5.6764 ("hc"); max |A - A_file|
= 0.0081; fixed-point residual |P(z*) - z*| = 3.3e-6.
"""

from __future__ import annotations

import json
import pathlib
from dataclasses import replace

import numpy as np
import pytest

from asym_biped_env.gait import gait_from_reference_orbit
from asym_biped_env.hybrid.step import StepOptions, simulate_step
from asym_biped_env.model import Stance
from asym_biped_env.poincare import (
    _central_jacobian,
    _perturbation,
    fixed_point_residual,
    phase_jacobians,
    phase_map,
    poincare_jacobian,
    pre_impact_state,
    return_map,
    spectral_radius,
)

LEFT, RIGHT = Stance.LEFT, Stance.RIGHT
STANCES = [LEFT, RIGHT]
STANCE_IDS = ["left", "right"]
ORBIT_PATH = pathlib.Path(__file__).resolve().parent / "data" / "reference_orbit.json"
MU = 0.7  # the orbit's peak friction ratio is 0.6028
BEZIER = StepOptions(rule="bezier", friction_coefficient=MU)  # the file's off-orbit rule
HC = StepOptions(rule="hc", friction_coefficient=MU)  # the paper's Eq. (18)


@pytest.fixture(scope="module")
def orbit():
    if not ORBIT_PATH.is_file():
        pytest.skip(f"reference orbit not found at {ORBIT_PATH}")
    return json.loads(ORBIT_PATH.read_text())


@pytest.fixture(scope="module")
def gait(orbit):
    return gait_from_reference_orbit(ORBIT_PATH)


@pytest.fixture(scope="module")
def model(gait):
    return gait.model


@pytest.fixture(scope="module")
def jacobians(gait):
    """rule -> (A, J_1, J_2), computed on first use (8 batched phase maps each)."""
    cache = {}

    def get(rule):
        if rule not in cache:
            cache[rule] = poincare_jacobian(gait, options=BEZIER if rule == "bezier" else HC)
        return cache[rule]

    return get


def de_casteljau(alpha, s):
    points = np.array(alpha, dtype=float)
    while points.shape[0] > 1:
        points = (1.0 - s) * points[:-1] + s * points[1:]
    return points[0]


# --------------------------------------------------------- reference orbit
def test_fixed_point_residual(gait, orbit):
    res = fixed_point_residual(gait, BEZIER)
    # the file is rounded to 1e-6, so the orbit closes to about 1e-5 (measured 3.3e-6 return,
    # 1.8e-6 left, 5.0e-6 right)
    assert np.linalg.norm(res["return"]) < 2e-5, res
    assert np.linalg.norm(res[LEFT]) < 2e-5, res
    assert np.linalg.norm(res[RIGHT]) < 2e-5, res
    np.testing.assert_allclose(gait.z_star(RIGHT), orbit["poincare"]["fixed_point"], rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.ci_subset
def test_poincare_jacobian_matches_reference_orbit(jacobians, orbit):
    A, j1, j2 = jacobians("bezier")
    rho = spectral_radius(A)
    # the file's implementation: 5.744868, ours 5.746204 (1.3e-3 apart). Ours moves by 3e-6
    # from step h = 1e-4 to h/2 and not at all with rtol 1e-10.
    assert abs(rho - 5.745) < 0.01, rho
    assert abs(rho - 5.746204) < 3e-5, rho
    np.testing.assert_allclose(A, orbit["poincare"]["jacobian"], rtol=0, atol=0.01)
    eig = np.sort(np.abs(np.linalg.eigvals(A)))
    np.testing.assert_allclose(eig, np.sort(np.abs(orbit["poincare"]["eigenvalues"])), rtol=0, atol=0.01)
    assert j1.stance == LEFT and j2.stance == RIGHT
    assert j1.A.shape == j2.A.shape == (3, 3) and j1.F.shape == j2.F.shape == (3, 6)
    np.testing.assert_array_equal(A, j2.A @ j1.A)  # Eq. (22)
    # measured 8.1e-6 and 4.1e-5
    assert j1.step_halving_change < 4e-4 and j2.step_halving_change < 4e-4, (j1.step_halving_change,
                                                                             j2.step_halving_change)


@pytest.mark.slow
def test_poincare_jacobian_with_hc_rule(jacobians):
    """The paper's h_c rule gives about 5.68 on this orbit (the file's rule 5.745).

    Measured: rho = 5.676486 at the default step h = 1e-4; 5.676482 at h = 5e-5, 5.676505 at
    2e-4; 5.676487 with rtol 1e-10 (the differences' and the integrator's errors, ~5e-6).
    Step-halving change 4.9e-4 (A_1) and 4.7e-5 (A_2)."""
    A, j1, j2 = jacobians("hc")
    rho = spectral_radius(A)
    assert abs(rho - 5.676486) < 5e-5, rho
    assert j1.step_halving_change < 1e-3 and j2.step_halving_change < 1e-3


@pytest.mark.slow
@pytest.mark.ci_subset
def test_return_map_differences_equal_chain_rule(gait, jacobians):
    """Central differences of P = P_2 o P_1 agree with A_2 A_1 (and not with A_1 A_2)."""
    A, j1, j2 = jacobians("bezier")
    A_direct = _central_jacobian(lambda pts: return_map(gait, pts, options=BEZIER), gait.z_star(RIGHT),
                                 np.full(3, 1e-4))
    np.testing.assert_allclose(A_direct, A, rtol=0, atol=1e-3)  # measured 6.5e-5
    assert np.max(np.abs(A_direct - j1.A @ j2.A)) > 1.0  # measured 6.5


# --------------------------------------------------- Jacobian convergence
def _jacobian_sequence(gait, stance, steps, options=BEZIER):
    z_prev = gait.z_star(stance.other)

    def fun(pts):
        r = phase_map(gait, stance, pts, options=options)
        assert all(f is None for f in r.failure), r.failure
        return r.z

    return [_central_jacobian(fun, z_prev, np.full(3, h)) for h in steps]


@pytest.mark.parametrize("stance", [pytest.param(LEFT, marks=[pytest.mark.slow, pytest.mark.ci_subset]),
                                    pytest.param(RIGHT, marks=pytest.mark.slow)], ids=STANCE_IDS)
def test_jacobian_converges_under_step_halving(gait, stance):
    J = _jacobian_sequence(gait, stance, (1e-3, 5e-4, 2.5e-4))
    d1 = np.max(np.abs(J[0] - J[1]))
    d2 = np.max(np.abs(J[1] - J[2]))
    # central differences: the change falls by about 4 per halving (measured 4.00 and 4.00;
    # d2 = 2.0e-4 left, 1.0e-3 right)
    assert d2 < 0.3 * d1, (d1, d2)
    assert d2 < 5e-3, (d1, d2)


@pytest.mark.slow
def test_phase_jacobians_step_halving_figure(gait):
    """phase_jacobians' own convergence figure is small, and is max |J(h) - J(h/2)|.

    Every robot of a batch integrates alone, with a fixed step and with the default adaptive
    one (its own step sizes), so the A of phase_jacobians (one batch for everything) equals a
    separate central difference to rounding. Measured: halving change 8.2e-4 (both), and the
    two A equal bitwise (both)."""
    fixed = replace(BEZIER, dt=2.5e-3)
    j = phase_jacobians(gait, LEFT, step_z=1e-3, step_beta=1e-3, options=fixed)
    assert j.step_halving_change < 1e-2
    J = _jacobian_sequence(gait, LEFT, (5e-4,), options=fixed)[0]
    np.testing.assert_allclose(j.A, J, rtol=0, atol=1e-9)  # its A is the one at h / 2
    j = phase_jacobians(gait, LEFT, step_z=1e-3, step_beta=1e-3, options=BEZIER)
    assert j.step_halving_change < 1e-2
    J = _jacobian_sequence(gait, LEFT, (5e-4,))[0]
    np.testing.assert_allclose(j.A, J, rtol=0, atol=1e-9)


# ------------------------------------------------------ pre-impact states
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_pre_impact_state_reproduces_nominal(gait, model, stance):
    phase = gait.phase(stance)
    q, dq, height = pre_impact_state(model, phase, gait.z_star(stance))
    q, dq = q[0], dq[0]
    # measured: height 2.2e-16, chart 2.2e-16, Bezier 2.3e-14 (left) / 7.8e-16 (right)
    assert abs(height[0]) < 1e-14
    assert abs(model.swing_foot_position(q, stance)[2]) < 1e-14
    # the chart coordinates are reproduced exactly
    np.testing.assert_allclose([q[1], -dq[0] - 0.5 * dq[2], dq[1]], gait.z_star(stance), rtol=0, atol=1e-14)
    # the state is on the nominal surface: q_a = Bezier(s), q1 = -theta - q3 / 2
    theta = -q[0] - 0.5 * q[2]
    s = (theta - phase.theta_ini) / (phase.theta_f - phase.theta_ini)
    np.testing.assert_allclose(q[2:], de_casteljau(phase.alpha, s), rtol=0, atol=3e-13)
    # and it is the file's pre-impact state. q to 1e-5; dq only to about 3e-4: the file is
    # rounded to 1e-6, which moves the guard's theta by ~1e-6, and d^2 q_a / dtheta^2 ~ 200
    # turns that into ~2.5e-4 rad/s (measured 8.7e-5 left, 2.5e-4 right).
    np.testing.assert_allclose(q, gait.q_minus[stance], rtol=0, atol=1e-5)
    np.testing.assert_allclose(dq, gait.dq_minus[stance], rtol=0, atol=5e-4)


def test_pre_impact_state_reproduces_a_simulated_step(gait, model):
    """Tighter: the chart of a simulated step's x^- rebuilds that x^- (h_c has vanished)."""
    imp = model.impact(gait.q_minus[RIGHT], gait.dq_minus[RIGHT], RIGHT)
    r = simulate_step(model, gait.phase(LEFT), imp.q_plus, imp.dq_plus, options=HC)
    assert r.failure is None
    q, dq, _ = pre_impact_state(model, gait.phase(LEFT), r.z)
    # measured 1.1e-14 (q) and 5.2e-13 (dq)
    np.testing.assert_allclose(q[0], r.q_minus, rtol=0, atol=2e-13)
    np.testing.assert_allclose(dq[0], r.dq_minus, rtol=0, atol=5e-12)


def test_pre_impact_state_is_batched(gait, model):
    z = gait.z_star(LEFT) + np.array([[0.0, 0.0, 0.0], [0.003, 0.02, -0.05], [-0.004, -0.03, 0.1]])
    q, dq, height = pre_impact_state(model, gait.phase(LEFT), z)
    assert q.shape == dq.shape == (3, 8) and height.shape == (3,)
    for i in range(3):
        qi, dqi, _ = pre_impact_state(model, gait.phase(LEFT), z[i])
        np.testing.assert_allclose(qi[0], q[i], rtol=0, atol=1e-13)
        np.testing.assert_allclose(dqi[0], dq[i], rtol=0, atol=1e-12)  # measured 2.4e-15 (q), 2.7e-13 (dq)
    assert np.all(np.abs(height) < 1e-14)  # measured 3.3e-16


# --------------------------------------------------------------- phase map
@pytest.mark.parametrize("dt, atol", [(2.5e-3, 1e-12), (None, 1e-12)], ids=["fixed-rk4", "adaptive"])
def test_phase_map_is_batched(gait, dt, atol):
    """Batched equals looped, to rounding: every robot of a batch integrates alone, also with
    the adaptive integrator (its own step sizes). Measured: 3.0e-14 (fixed), 1.7e-14 (adaptive)
    in z, q^- and the step time."""
    options = replace(BEZIER, dt=dt)
    z = gait.z_star(RIGHT) + np.array([[0.0, 0.0, 0.0], [0.002, 0.01, -0.02], [-0.002, -0.01, 0.03]])
    batch = phase_map(gait, LEFT, z, options=options)
    assert batch.failure == [None, None, None]
    assert batch.z.shape == (3, 3)
    assert len({tuple(row) for row in batch.z.round(9)}) == 3  # three different answers
    for i in range(3):
        single = phase_map(gait, LEFT, z[i], options=options)
        assert single.failure == [None]
        np.testing.assert_allclose(single.z[0], batch.z[i], rtol=0, atol=atol)
        np.testing.assert_allclose(single.q_minus[0], batch.q_minus[i], rtol=0, atol=atol)
        assert abs(single.step_time[0] - batch.step_time[i]) < atol


def test_return_map_failure_raises_runtime_error_naming_it(gait):
    # a theta rate of 0.05 rad/s at the end of right support: the next step falls back
    with pytest.raises(RuntimeError, match=r"P_1.*theta reversal"):
        return_map(gait, np.array([0.045, 0.05, 0.6]), options=BEZIER)


def test_phase_jacobians_failure_names_the_perturbation(gait):
    """A perturbed step that fails is named (which row of the batch, which step) in the error;
    with mu = 0.05 every step slips, so the first row fails: z_prev + step_z in q2."""
    with pytest.raises(RuntimeError, match=r"A_1, F_1: 36 of 36 perturbed steps failed, the first with z_prev "
                                           r"\+0.0002 in q2 \(slip\)"):
        phase_jacobians(gait, LEFT, step_z=2e-4, options=StepOptions(friction_coefficient=0.05))
    rows = [_perturbation(i, 1e-4, 2e-4) for i in range(36)]
    assert rows[4] == "with z_prev -0.0001 in dtheta" and rows[6] == "with beta +0.0002 in component 1"
    assert rows[17] == "with beta -0.0002 in component 6" and rows[18] == "with z_prev +5e-05 in q2"
    assert rows[35] == "with beta -0.0001 in component 6" and len(set(rows)) == 36


@pytest.mark.parametrize("z", [np.array([0.0, np.nan, 0.0]), np.array([np.inf, 1.0, 0.0]), np.zeros(2),
                               np.zeros((2, 4)), np.zeros((1, 2, 3))],
                         ids=["nan", "inf", "short", "wide", "3d"])
def test_bad_z_raises(gait, z):
    with pytest.raises(ValueError, match="z_prev"):
        phase_map(gait, LEFT, z)


# ------------------------------------------------------------------ parameter sensitivity
@pytest.fixture(scope="module")
def shipped_sensitivity():
    from asym_biped_env import load_gait
    from asym_biped_env.poincare import parameter_sensitivity

    gait = load_gait()
    return gait, parameter_sensitivity(gait)


def test_the_first_steps_sensitivity_is_the_independently_measured_one(shipped_sensitivity):
    """One step with beta = 0 from the default gait's start, one field 1 % off: the section
    deviation in boxes of the paper's perturbation, as the independent study measured it
    (shared design notes, model error after one step: L1, L2, L4, L5 7.7-13.6 boxes of q2, W 1.55,
    L3 0.35, any mass 0.05-0.5)."""
    _, sens = shipped_sensitivity
    box = np.array([0.01, 0.05, 0.05])
    q2 = {f: abs(0.01 * sens.first_step[0, k] / box[0]) for k, f in enumerate(sens.fields)}
    assert all(7.7 <= q2[f] <= 13.6 for f in ("L1", "L2", "L4", "L5")), q2
    assert q2["W"] == pytest.approx(1.55, abs=0.05) and q2["L3"] == pytest.approx(0.35, abs=0.03)
    assert all(q2[f] <= 0.5 for f in ("m1", "m2", "m3", "m4", "m5")), q2


def test_the_fixed_point_sensitivity_predicts_a_changed_robots_fixed_point(shipped_sensitivity):
    """The changed robot's own fixed point (beta = 0), by Newton steps on P(z) = z, moves as
    (I - A)^-1 dP/dp predicts (measured: within 0.3 % for L4 x 1.0001)."""
    from asym_biped_env.poincare import poincare_jacobian, return_map

    gait, sens = shipped_sensitivity
    k = sens.fields.index("L4")
    changed = replace(gait, params=replace(gait.params, L4=1.0001 * gait.params.L4))
    A = poincare_jacobian(gait)[0]
    z = gait.z_star(Stance.RIGHT)
    for _ in range(6):
        z = z + np.linalg.solve(np.eye(3) - A, return_map(changed, z[None])[0] - z)
    np.testing.assert_allclose(z - gait.z_star(Stance.RIGHT), 1e-4 * sens.fixed_point[:, k], rtol=0.02, atol=1e-8)
    # and its end of left support: the first phase's map from that fixed point
    z1 = phase_map(changed, Stance.LEFT, z[None]).z[0]
    np.testing.assert_allclose(z1 - gait.z_star(Stance.LEFT), 1e-4 * sens.left_fixed_point[:, k], rtol=0.02, atol=1e-8)
    shift = sens.orbit_shift(1e-4 * np.eye(len(sens.fields))[k])
    np.testing.assert_allclose(shift[Stance.LEFT], 1e-4 * sens.left_fixed_point[:, k])
    np.testing.assert_allclose(shift[Stance.RIGHT], 1e-4 * sens.fixed_point[:, k])


def test_first_step_sensitivity_is_the_changed_robots_first_step(shipped_sensitivity):
    """first_step_sensitivity alone gives parameter_sensitivity's first step, and predicts the
    nonlinear first step of a robot with L4 x 1.001 (from z_2*, beta = 0) to 5 %."""
    from asym_biped_env.poincare import first_step_sensitivity

    gait, sens = shipped_sensitivity
    first = first_step_sensitivity(gait, ("L1", "L4"))
    np.testing.assert_array_equal(first, sens.first_step[:, [sens.fields.index("L1"), sens.fields.index("L4")]])
    z2 = gait.z_star(Stance.RIGHT)[None]
    changed = replace(gait, params=replace(gait.params, L4=1.001 * gait.params.L4))
    moved = phase_map(changed, LEFT, z2).z[0] - phase_map(gait, LEFT, z2).z[0]
    np.testing.assert_allclose(moved, 1e-3 * first[:, 1], rtol=0.05, atol=1e-4)
