"""Physics tests of :class:`BipedModel` against independent oracles.

The oracles do not reuse the implementation's expressions:

* ``fk`` below is a forward kinematics written straight from the frame table of
  ``docs/conventions.md`` ("Geometry and frames") with numpy rotation matrices (the model
  uses generated straight-line code from a symbolic derivation);
* derivatives are checked by central finite differences, which must converge under step
  halving;
* the dynamics are checked by physical laws: the Lagrangian identity, energy conservation,
  Newton's law for the centre of mass, impulse-momentum balance at impact, mirror symmetry.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from asym_biped_env.model import BipedModel, ImpactResult, Stance
from asym_biped_env.params import BipedParams

LEFT, RIGHT = Stance.LEFT, Stance.RIGHT
STANCES = [LEFT, RIGHT]
STANCE_IDS = ["left", "right"]

# Paper Sect. 4 pre-impact states (copied from tests/data/published_values.json).
X1_MINUS_Q = np.array([-0.333, -0.027, 0.360, -0.293, 0.064, 0.038, -0.506, 0.212])
X1_MINUS_DQ = np.array([-1.184, -0.477, 0.099, 0.278, -0.100, 0.099, 1.398, 0.0])
X2_MINUS_Q = np.array([-0.365, 0.041, 0.229, -0.391, -0.055, -0.009, -0.881, 0.167])
X2_MINUS_DQ = np.array([-0.420, 0.487, -1.941, -1.128, 0.861, 0.407, -2.477, -1.674])
PUBLISHED = {
    "x1_minus-left": (X1_MINUS_Q, X1_MINUS_DQ, LEFT),
    "x2_minus-right": (X2_MINUS_Q, X2_MINUS_DQ, RIGHT),
}

# Every length and mass different, so that a swapped shin/thigh or left/right cannot hide
# behind the paper's equal shin and thigh lengths.
DISTINCT = BipedParams(L1=0.31, L2=0.27, L3=0.07, L4=0.25, L5=0.22, W=0.17,
                       m1=0.9, m2=1.3, m3=4.1, m4=1.1, m5=0.7, g=9.7)
PARAMS = {"fig1": BipedParams(), "distinct": DISTINCT}

EX, EY, EZ = np.eye(3)
S_MIRROR = np.diag([1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])


# ------------------------------------------------------------------ independent FK
def rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class FK(NamedTuple):
    positions: np.ndarray  # (5, 3): stance shin, stance thigh, torso, swing thigh, swing shin
    masses: np.ndarray  # (5,) in the same order
    foot: np.ndarray  # (3,) swing foot
    r5: np.ndarray  # (3, 3) swing shin frame


def leg_data(params: BipedParams, stance):
    """(stance shin, stance thigh, sigma, swing thigh, swing shin), masses in chain order."""
    p = params
    if int(stance) == 1:
        return (p.L1, p.L2, 1.0, p.L4, p.L5), np.array([p.m1, p.m2, p.m3, p.m4, p.m5])
    return (p.L5, p.L4, -1.0, p.L2, p.L1), np.array([p.m5, p.m4, p.m3, p.m2, p.m1])


def fk(q, stance, params: BipedParams) -> FK:
    """Forward kinematics from the conventions table, stance foot at the origin, q0 = 0."""
    (l_shin, l_thigh, sigma, l_swthigh, l_swshin), masses = leg_data(params, stance)
    q1, q2, q3, q4, q5, q6, q7, q8 = q
    R1 = ry(q1) @ rx(q2)
    knee = l_shin * R1 @ EZ
    R2 = R1 @ ry(q3)
    hip = knee + l_thigh * R2 @ EZ
    R3 = R2 @ ry(q4) @ rx(q5)
    hip_sw = hip + sigma * params.W * R3 @ EY
    torso = 0.5 * (hip + hip_sw) + 0.5 * params.L3 * R3 @ EZ
    R4 = R3 @ rx(-q6) @ ry(-q7)
    knee_sw = hip_sw - l_swthigh * R4 @ EZ
    R5 = R4 @ ry(-q8)
    foot = knee_sw - l_swshin * R5 @ EZ
    positions = np.array([
        0.5 * knee,
        0.5 * (knee + hip),
        torso,
        0.5 * (hip_sw + knee_sw),
        0.5 * (knee_sw + foot),
    ])
    return FK(positions, masses, foot, R5)


def zyx_of(R):
    """R = Rz(psi) Ry(a) Rx(b) -> (psi, a, b), by hand from the matrix entries."""
    a = np.arcsin(-R[2, 0])
    psi = np.arctan2(R[1, 0], R[0, 0])
    b = np.arctan2(R[2, 1], R[2, 2])
    return psi, a, b


def random_states(seed, n):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.6, 0.6, size=(n, 8)), rng.normal(0.0, 1.0, size=(n, 8))


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def assert_fd_converges(analytic, fd, h, label, floor=1e-9):
    """``fd(h)`` approximates ``analytic`` to second order: halving h quarters the error."""
    e1 = np.max(np.abs(fd(h) - analytic))
    e2 = np.max(np.abs(fd(h / 2) - analytic))
    scale = max(np.max(np.abs(analytic)), 1.0)
    assert e2 < 1e-5 * scale, f"{label}: FD error {e2:.3e} at h/2 (h={h})"
    if e2 > floor:
        ratio = e2 / e1
        assert 0.18 < ratio < 0.32, f"{label}: FD error ratio {ratio:.3f} (errors {e1:.3e}, {e2:.3e})"


def model_for(params_id):
    return BipedModel(PARAMS[params_id])


# ======================================================================== 1. FK
@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_forward_kinematics_matches_independent_fk(params_id, stance):
    model = model_for(params_id)
    rng = np.random.default_rng(101 + int(stance))
    qs = np.vstack([rng.uniform(-1.2, 1.2, size=(10, 8)), X1_MINUS_Q, X2_MINUS_Q])
    for q in qs:
        ref = fk(q, stance, PARAMS[params_id])
        np.testing.assert_allclose(model.mass_positions(q, stance), ref.positions, rtol=0, atol=1e-14)
        np.testing.assert_allclose(model.swing_foot_position(q, stance), ref.foot, rtol=0, atol=1e-14)
        com = ref.masses @ ref.positions / ref.masses.sum()
        np.testing.assert_allclose(model.com_position(q, stance), com, rtol=0, atol=1e-14)


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_straight_upright_pose(stance):
    """q = 0: legs vertical, hips on the y axis at height shin + thigh, swing foot on the ground."""
    p = DISTINCT
    model = BipedModel(p)
    (l_shin, l_thigh, sigma, l_swthigh, l_swshin), _ = leg_data(p, stance)
    pos = model.mass_positions(np.zeros(8), stance)
    h = l_shin + l_thigh
    y = sigma * p.W
    expected = np.array([
        [0, 0, l_shin / 2],
        [0, 0, l_shin + l_thigh / 2],
        [0, y / 2, h + p.L3 / 2],
        [0, y, h - l_swthigh / 2],
        [0, y, h - l_swthigh - l_swshin / 2],
    ])
    np.testing.assert_allclose(pos, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(model.swing_foot_position(np.zeros(8), stance),
                               [0, y, h - l_swthigh - l_swshin], rtol=0, atol=1e-15)


def test_skeleton_matches_independent_fk():
    model = BipedModel(DISTINCT)
    rng = np.random.default_rng(7)
    for stance in STANCES:
        q = rng.uniform(-0.8, 0.8, 8)
        ref = fk(q, stance, DISTINCT)
        sk = model.skeleton(q, stance)
        assert sk.shape == (7, 3)
        np.testing.assert_allclose(sk[0], 0.0, atol=1e-15)  # stance foot
        np.testing.assert_allclose(sk[5], ref.foot, atol=1e-14)  # swing foot
        # Link midpoints of the skeleton are the point masses.
        np.testing.assert_allclose(0.5 * (sk[0] + sk[1]), ref.positions[0], atol=1e-14)
        np.testing.assert_allclose(0.5 * (sk[1] + sk[2]), ref.positions[1], atol=1e-14)
        np.testing.assert_allclose(0.5 * (sk[3] + sk[4]), ref.positions[3], atol=1e-14)
        np.testing.assert_allclose(0.5 * (sk[4] + sk[5]), ref.positions[4], atol=1e-14)
        # Torso end is L3 above the hip midpoint; the mass is halfway.
        mid = 0.5 * (sk[2] + sk[3])
        np.testing.assert_allclose(0.5 * (mid + sk[6]), ref.positions[2], atol=1e-14)


# ==================================================================== 2. D is SPD
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_mass_matrix_symmetric_positive_definite_random(stance):
    model = BipedModel()
    rng = np.random.default_rng(202)
    for q in rng.uniform(-1.0, 1.0, size=(20, 8)):
        D = model.mass_matrix(q, stance)
        assert D.shape == (8, 8)
        np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-15 * np.abs(D).max())
        assert np.linalg.eigvalsh(D).min() > 0
        np.linalg.cholesky(D)


@pytest.mark.parametrize("case", list(PUBLISHED))
def test_mass_matrix_spd_at_published_states(case):
    q, _, stance = PUBLISHED[case]
    D = BipedModel().mass_matrix(q, stance)
    np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-15 * np.abs(D).max())
    lam = np.linalg.eigvalsh(D)
    assert lam.min() > 0
    if case.startswith("x1"):
        # docs/conventions.md, "Impact (Eq. 5)": the smallest eigenvalue of D(q) at q1^- is
        # about 2e-4 kg m^2.
        assert 1e-4 < lam.min() < 5e-4, lam.min()


def test_mass_matrix_equals_dynamics_D():
    model = BipedModel(DISTINCT)
    q, dq = random_states(3, 1)
    for stance in STANCES:
        D, H = model.dynamics(q[0], dq[0], stance)
        np.testing.assert_allclose(model.mass_matrix(q[0], stance), D, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(model.bias_forces(q[0], dq[0], stance), H, rtol=1e-13, atol=1e-13)


# ========================================================== 3. D is the KE Hessian
def fd_mass_velocities(q, dq, stance, params, h=1e-6):
    """Mass velocities (5, 3) by central differences of the independent FK."""
    return (fk(q + h * dq, stance, params).positions - fk(q - h * dq, stance, params).positions) / (2 * h)


@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_mass_matrix_is_kinetic_energy_hessian(params_id, stance):
    params = PARAMS[params_id]
    model = BipedModel(params)
    _, masses = leg_data(params, stance)
    qs, dqs = random_states(303 + int(stance), 4)
    qs = np.vstack([qs, X1_MINUS_Q, X2_MINUS_Q])
    dqs = np.vstack([dqs, X1_MINUS_DQ, X2_MINUS_DQ])
    for q, dq in zip(qs, dqs):
        D = model.mass_matrix(q, stance)
        # Quadratic form against FD kinetic energy.
        v = fd_mass_velocities(q, dq, stance, params)
        T_fd = 0.5 * np.sum(masses * np.sum(v * v, axis=1))
        assert 0.5 * dq @ D @ dq == pytest.approx(T_fd, rel=1e-8)
        assert model.energy(q, dq, stance)[0] == pytest.approx(T_fd, rel=1e-8)
        # Full matrix: D = d^2 T / d dq^2 = sum m_i J_i^T J_i with FD Jacobians of the FK.
        J = np.stack([fd_mass_velocities(q, e, stance, params) for e in np.eye(8)], axis=-1)
        D_fd = np.einsum("p,pki,pkj->ij", masses, J, J)
        np.testing.assert_allclose(D, D_fd, rtol=0, atol=1e-8 * np.abs(D_fd).max())


# ====================================================== 4. gravity = grad potential
@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_gravity_is_gradient_of_potential(params_id, stance):
    params = PARAMS[params_id]
    model = BipedModel(params)
    _, masses = leg_data(params, stance)
    qs, _ = random_states(404 + int(stance), 5)
    qs = np.vstack([qs, X1_MINUS_Q, X2_MINUS_Q])
    zero = np.zeros(8)

    def potential(q):
        return model.energy(q, zero, stance)[1]

    for q in qs:
        # The potential itself against the independent FK: g sum m_i z_i.
        V_ref = params.g * masses @ fk(q, stance, params).positions[:, 2]
        assert potential(q) == pytest.approx(V_ref, rel=1e-13, abs=1e-13)
        G = model.gravity_forces(q, stance)
        np.testing.assert_allclose(G, model.bias_forces(q, zero, stance), rtol=1e-13, atol=1e-13)

        def fd(h, q=q):
            return np.array([(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(8)])

        assert_fd_converges(G, fd, 1e-3, f"gravity q={q}", floor=1e-8)


# ================================================================ 5. Coriolis terms
@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_coriolis_lagrangian_identity(params_id, stance):
    """H - G = Ddot dq - 1/2 d/dq (dq^T D dq)  (equivalently Ddot - 2C is skew)."""
    model = BipedModel(PARAMS[params_id])
    qs, dqs = random_states(505 + int(stance), 4)
    qs = np.vstack([qs, X1_MINUS_Q, X2_MINUS_Q])
    dqs = np.vstack([3 * dqs, X1_MINUS_DQ, X2_MINUS_DQ])
    h = 1e-5
    for q, dq in zip(qs, dqs):
        _, H = model.dynamics(q, dq, stance)
        G = model.gravity_forces(q, stance)
        Ddot = (model.mass_matrix(q + h * dq, stance) - model.mass_matrix(q - h * dq, stance)) / (2 * h)
        grad_T2 = np.array([
            (dq @ model.mass_matrix(q + h * e, stance) @ dq - dq @ model.mass_matrix(q - h * e, stance) @ dq)
            / (2 * h)
            for e in np.eye(8)
        ])
        rhs = Ddot @ dq - 0.5 * grad_T2
        np.testing.assert_allclose(H - G, rhs, rtol=0, atol=1e-6 * max(np.abs(rhs).max(), 1e-3))
        # The Coriolis part is quadratic in dq: H(q, 2dq) - G = 4 (H(q, dq) - G).
        _, H2 = model.dynamics(q, 2 * dq, stance)
        np.testing.assert_allclose(H2 - G, 4 * (H - G), rtol=1e-12, atol=1e-12)


# ============================================================ 6. energy conservation
@pytest.mark.parametrize("case", list(PUBLISHED))
def test_energy_conserved_with_zero_torque(case):
    q0, dq0, stance = PUBLISHED[case]
    model = BipedModel()
    u = np.zeros(6)

    def rhs(t, x):
        return np.concatenate([x[8:], model.accelerations(x[:8], x[8:], u, stance)])

    sol = solve_ivp(rhs, (0.0, 0.3), np.concatenate([q0, dq0]), method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=False)
    assert sol.status == 0, sol.message
    T, V = model.energy(sol.y[:8].T, sol.y[8:].T, stance)
    E = T + V
    drift = np.max(np.abs(E - E[0])) / abs(E[0])
    assert drift < 1e-8, drift
    # Guard that the test is not vacuous: the robot really moved and exchanged energy.
    assert np.max(np.abs(sol.y[:8, -1] - q0)) > 0.3
    assert np.ptp(T) > 1.0


def test_accelerations_solve_equation_of_motion():
    model = BipedModel(DISTINCT)
    rng = np.random.default_rng(66)
    B = model.actuation_matrix
    for stance in STANCES:
        q, dq, u = rng.uniform(-0.6, 0.6, 8), rng.normal(size=8), rng.normal(size=6)
        ddq = model.accelerations(q, dq, u, stance)
        D, H = model.dynamics(q, dq, stance)
        np.testing.assert_allclose(D @ ddq + H, B @ u, rtol=0, atol=1e-10)


# ============================================================= 7. ground reaction
@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_ground_reaction_force_is_newton_for_com(params_id, stance):
    """F = M (a_com + g e_z), a_com by second differences of the independent FK's COM."""
    params = PARAMS[params_id]
    model = BipedModel(params)
    _, masses = leg_data(params, stance)
    M = masses.sum()
    rng = np.random.default_rng(707 + int(stance))

    def com(q):
        return masses @ fk(q, stance, params).positions / M

    cases = [(rng.uniform(-0.6, 0.6, 8), rng.normal(size=8), rng.normal(size=8) * 5) for _ in range(4)]
    for q, dq, _ in [*cases[:2], (X1_MINUS_Q, X1_MINUS_DQ, None), (X2_MINUS_Q, X2_MINUS_DQ, None)]:
        cases.append((q, dq, model.accelerations(q, dq, rng.normal(size=6), stance)))
    for q, dq, ddq in cases:
        F = model.ground_reaction_force(q, dq, ddq, stance)

        def second_diff(h, q=q, dq=dq, ddq=ddq):
            path = lambda t: q + t * dq + 0.5 * t * t * ddq  # noqa: E731
            return (com(path(h)) - 2 * com(path(0.0)) + com(path(-h))) / h**2

        # Richardson extrapolation of the O(h^2) second difference; the step is shortened
        # for fast paths (random torques give thousands of rad/s^2: D is ill-conditioned).
        h = 1e-3 * min(1.0, 3.0 / np.abs(dq).max(), np.sqrt(10.0 / np.abs(ddq).max()))
        a_com = (4 * second_diff(h / 2) - second_diff(h)) / 3
        F_ref = M * (a_com + params.g * EZ)
        np.testing.assert_allclose(F, F_ref, rtol=0, atol=1e-6 * max(np.abs(F_ref).max(), 1.0))
    # At rest the ground carries the weight.
    np.testing.assert_allclose(model.ground_reaction_force(cases[0][0], np.zeros(8), np.zeros(8), stance),
                               [0, 0, M * params.g], rtol=0, atol=1e-12)


def test_ground_reaction_force_along_trajectory():
    """Along a simulated fall, F = M (d/dt v_com + g e_z), d/dt by differences of v_com(t)."""
    model = BipedModel()
    stance = LEFT
    u = np.zeros(6)

    def rhs(t, x):
        return np.concatenate([x[8:], model.accelerations(x[:8], x[8:], u, stance)])

    t_mid, h = 0.1, 1e-4
    sol = solve_ivp(rhs, (0.0, t_mid + 2 * h), np.concatenate([X1_MINUS_Q, X1_MINUS_DQ]),
                    method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    M = model.params.total_mass

    def v_com(t):
        x = sol.sol(t)
        return model.com_jacobian(x[:8], stance) @ x[8:]

    a_com = (v_com(t_mid + h) - v_com(t_mid - h)) / (2 * h)
    x = sol.sol(t_mid)
    ddq = model.accelerations(x[:8], x[8:], u, stance)
    F = model.ground_reaction_force(x[:8], x[8:], ddq, stance)
    np.testing.assert_allclose(F, M * (a_com + model.params.g * EZ), rtol=0, atol=1e-5 * np.abs(F).max())


# ==================================================================== 8. Jacobians
def fd_jacobian(f, q, h):
    return np.stack([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(8)], axis=-1)


JACOBIAN_CASES = {
    "swing_foot": ("swing_foot_position", "swing_foot_jacobian"),
    "com": ("com_position", "com_jacobian"),
    "masses": ("mass_positions", "mass_jacobians"),
}


@pytest.mark.parametrize("which", list(JACOBIAN_CASES))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_jacobians_match_finite_differences(which, stance):
    model = BipedModel(DISTINCT)
    pos_name, jac_name = JACOBIAN_CASES[which]
    pos, jac = getattr(model, pos_name), getattr(model, jac_name)
    qs, _ = random_states(808 + int(stance), 4)
    for q in np.vstack([qs, X1_MINUS_Q]):
        J = jac(q, stance)
        assert J.shape == (*pos(q, stance).shape, 8)
        assert_fd_converges(J, lambda h, q=q: fd_jacobian(lambda x: pos(x, stance), q, h), 1e-3,
                            f"{jac_name} q={q}")


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_swing_foot_velocity_is_jacobian_times_rate(stance):
    model = BipedModel(DISTINCT)
    qs, dqs = random_states(818, 3)
    for q, dq in zip(qs, dqs):
        v = model.swing_foot_velocity(q, dq, stance)
        np.testing.assert_allclose(v, model.swing_foot_jacobian(q, stance) @ dq, rtol=0, atol=1e-14)
        fd = lambda h, q=q, dq=dq: (fk(q + h * dq, stance, DISTINCT).foot  # noqa: E731
                                    - fk(q - h * dq, stance, DISTINCT).foot) / (2 * h)
        assert_fd_converges(v, fd, 1e-3, "swing foot velocity")


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_swing_foot_acceleration_bias_is_time_derivative_of_J_dq(stance):
    model = BipedModel(DISTINCT)
    qs, dqs = random_states(828 + int(stance), 4)
    qs = np.vstack([qs, X1_MINUS_Q, X2_MINUS_Q])
    dqs = np.vstack([2 * dqs, X1_MINUS_DQ, X2_MINUS_DQ])
    for q, dq in zip(qs, dqs):
        bias = model.swing_foot_acceleration_bias(q, dq, stance)

        def fd(h, q=q, dq=dq):
            Jp = model.swing_foot_jacobian(q + h * dq, stance)
            Jm = model.swing_foot_jacobian(q - h * dq, stance)
            return (Jp - Jm) @ dq / (2 * h)

        assert_fd_converges(bias, fd, 1e-3, f"acceleration bias q={q}")
        # Foot acceleration along q(t) = q + t dq + t^2/2 ddq is J ddq + bias: second
        # difference of the independent FK's foot position.
        ddq = np.random.default_rng(1).normal(size=8)

        def foot_acc(h, q=q, dq=dq, ddq=ddq):
            path = lambda t: q + t * dq + 0.5 * t * t * ddq  # noqa: E731
            f = lambda t: fk(path(t), stance, DISTINCT).foot  # noqa: E731
            return (f(h) - 2 * f(0.0) + f(-h)) / h**2

        acc = model.swing_foot_jacobian(q, stance) @ ddq + bias
        acc_fd = (4 * foot_acc(5e-4) - foot_acc(1e-3)) / 3
        np.testing.assert_allclose(acc, acc_fd, rtol=0, atol=1e-6 * max(np.abs(acc).max(), 1.0))


# ======================================================================= 9. impact
def extended_point_velocities(dq_e, points, jacs):
    """Velocities (n, 3) in the old frame from [x, y, z, q0, q1..q8] rates, at q0 = 0."""
    base, dq0, dqj = dq_e[:3], dq_e[3], dq_e[4:]
    return np.array([base + np.cross(dq0 * EZ, p) + J @ dqj for p, J in zip(points, jacs)])


def impact_cases():
    cases = dict(PUBLISHED)
    rng = np.random.default_rng(909)
    for stance in STANCES:
        q = rng.uniform(-0.4, 0.4, 8)
        dq = rng.normal(size=8)
        cases[f"random-{STANCE_IDS[stance - 1]}"] = (q, dq, stance)
    return cases


IMPACT_CASES = impact_cases()


@pytest.fixture(scope="module", params=list(IMPACT_CASES))
def impact_case(request):
    q, dq, stance = IMPACT_CASES[request.param]
    model = BipedModel()
    res = model.impact(q, dq, stance)
    return request.param, model, q, dq, stance, res


def test_impact_result_shapes(impact_case):
    _, _, q, _, stance, res = impact_case
    assert isinstance(res, ImpactResult)
    assert res.q_plus.shape == (8,) and res.dq_plus.shape == (8,)
    assert res.impulse.shape == (4,) and res.trailing_foot_velocity.shape == (3,)
    assert np.shape(res.heading) == () and res.dq_extended_plus.shape == (12,)
    assert res.stance_plus == (RIGHT if stance == LEFT else LEFT)
    # Impact is instantaneous: the joints are only relabeled, q+ = relabel(q-).
    q_rel, heading = BipedModel().relabel(q, stance)
    np.testing.assert_allclose(res.q_plus, q_rel, rtol=0, atol=1e-14)
    assert res.heading == pytest.approx(heading, abs=1e-14)


def test_impact_striking_foot_comes_to_rest(impact_case):
    _, model, q, dq, stance, res = impact_case
    dq_e = res.dq_extended_plus
    foot = fk(q, stance, model.params).foot
    v_foot = extended_point_velocities(dq_e, [foot], [model.swing_foot_jacobian(q, stance)])[0]
    np.testing.assert_allclose(v_foot, 0.0, atol=1e-10)
    # Before impact it was moving (the test is not vacuous).
    assert np.linalg.norm(model.swing_foot_velocity(q, dq, stance)) > 0.1

    # Heading rate of the striking (new stance) shin, Rz(q0) R5(q), by differences of the
    # independent FK: zero after impact.
    def heading(t):
        return zyx_of(rz(t * dq_e[3]) @ fk(q + t * dq_e[4:], stance, model.params).r5)[0]

    h = 1e-6
    dpsi = (heading(h) - heading(-h)) / (2 * h)
    assert abs(dpsi) < 1e-7, dpsi


def test_impact_trailing_foot_velocity_is_base_rate(impact_case):
    _, _, _, _, _, res = impact_case
    # The old stance foot is the origin of the extended coordinates: its velocity is the base rate.
    np.testing.assert_allclose(res.trailing_foot_velocity, res.dq_extended_plus[:3], rtol=0, atol=1e-14)


def test_impact_kinetic_energy(impact_case):
    _, model, q, dq, stance, res = impact_case
    T_minus = model.energy(q, dq, stance)[0]
    T_plus = model.energy(res.q_plus, res.dq_plus, res.stance_plus)[0]
    # Kinetic energy in extended coordinates from the point velocities, old frame.
    ref = fk(q, stance, model.params)
    v_plus = extended_point_velocities(res.dq_extended_plus, ref.positions, model.mass_jacobians(q, stance))
    T_ext = 0.5 * np.sum(ref.masses * np.sum(v_plus**2, axis=1))
    assert T_plus == pytest.approx(T_ext, rel=1e-10)
    assert T_plus <= T_minus * (1 + 1e-12), (T_minus, T_plus)
    # Plastic impact: the loss is the kinetic energy of the velocity jump (Carnot).
    v_minus = model.mass_jacobians(q, stance) @ dq
    dv = v_plus - v_minus
    loss = 0.5 * np.sum(ref.masses * np.sum(dv**2, axis=1))
    assert T_minus - T_plus == pytest.approx(loss, rel=1e-8, abs=1e-12)


@pytest.mark.parametrize("case", list(PUBLISHED))
def test_impact_published_states_are_physical(case):
    q, dq, stance = PUBLISHED[case]
    res = BipedModel().impact(q, dq, stance)
    assert res.impulse[2] > 0, res.impulse  # the ground pushes, it does not pull
    assert res.trailing_foot_velocity[2] > 0, res.trailing_foot_velocity  # old stance foot lifts off
    # docs/conventions.md, "Impact (Eq. 5)": the impact gives joint velocities of about
    # 15 rad/s at x1^- and 23 rad/s at x2^-.
    assert 5 < np.abs(res.dq_plus).max() < 40


def test_impact_angular_momentum_about_contact(impact_case):
    _, model, q, dq, stance, res = impact_case
    ref = fk(q, stance, model.params)
    jacs = model.mass_jacobians(q, stance)
    p_c = ref.foot
    v_minus = jacs @ dq
    v_plus = extended_point_velocities(res.dq_extended_plus, ref.positions, jacs)

    def L(v):
        return np.sum(ref.masses[:, None] * np.cross(ref.positions - p_c, v), axis=0)

    dL = L(v_plus) - L(v_minus)
    # The yaw-moment row constrains psi of R5 = Rz(psi) Ry(a) Rx(b); its generalised force
    # is a moment F_yaw * d(dpsi)/d(omega) = F_yaw (tan a cos psi, tan a sin psi, 1).
    psi, a, _ = zyx_of(ref.r5)
    moment = res.impulse[3] * np.array([np.tan(a) * np.cos(psi), np.tan(a) * np.sin(psi), 1.0])
    np.testing.assert_allclose(dL, moment, rtol=0, atol=1e-10)
    assert np.linalg.norm(dL) < 1e-2 * np.linalg.norm(L(v_minus)) + 1e-2  # nearly conserved


def test_impact_linear_momentum_equals_impulse(impact_case):
    _, model, q, dq, stance, res = impact_case
    ref = fk(q, stance, model.params)
    jacs = model.mass_jacobians(q, stance)
    v_minus = jacs @ dq
    v_plus = extended_point_velocities(res.dq_extended_plus, ref.positions, jacs)
    dP = np.sum(ref.masses[:, None] * (v_plus - v_minus), axis=0)
    # The old stance foot lifts off, so only the striking foot's impulse acts.
    np.testing.assert_allclose(dP, res.impulse[:3], rtol=0, atol=1e-10)


# ==================================================================== 10. relabel
@pytest.mark.parametrize("params_id", list(PARAMS))
@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_relabel_keeps_masses_in_place(params_id, stance):
    params = PARAMS[params_id]
    model = BipedModel(params)
    stance_plus = RIGHT if stance == LEFT else LEFT
    rng = np.random.default_rng(1010 + int(stance))
    qs = np.vstack([rng.uniform(-0.8, 0.8, size=(8, 8)), X1_MINUS_Q, X2_MINUS_Q])
    for q in qs:
        q_plus, heading = model.relabel(q, stance)
        old = fk(q, stance, params)
        new = fk(q_plus, stance_plus, params)
        moved = new.positions @ rz(heading).T + old.foot
        np.testing.assert_allclose(moved, old.positions[::-1], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(new.masses, old.masses[::-1])
        # The new swing foot is the old stance foot (the origin).
        np.testing.assert_allclose(new.foot @ rz(heading).T + old.foot, 0.0, atol=1e-12)
        # Heading is that of the old swing shin frame.
        assert heading == pytest.approx(zyx_of(old.r5)[0], abs=1e-13)


@pytest.mark.parametrize("case", list(IMPACT_CASES))
def test_relabel_post_impact_velocities(case):
    q, dq, stance = IMPACT_CASES[case]
    model = BipedModel()
    res = model.impact(q, dq, stance)
    old = fk(q, stance, model.params)
    v_ext = extended_point_velocities(res.dq_extended_plus, old.positions, model.mass_jacobians(q, stance))
    v_new = model.mass_jacobians(res.q_plus, res.stance_plus) @ res.dq_plus
    np.testing.assert_allclose(v_new @ rz(res.heading).T, v_ext[::-1], rtol=0, atol=1e-10)
    # The relabeled joint rates are the old ones reversed.
    np.testing.assert_allclose(res.dq_plus[2:], res.dq_extended_plus[4:][::-1][:6], rtol=0, atol=1e-13)


# ============================================================ 11. batched == looped
N_BATCH = 7
MIXED = np.array([1, 2, 1, 1, 2, 2, 1])


def _batch_data():
    rng = np.random.default_rng(1111)
    q = rng.uniform(-0.5, 0.5, size=(N_BATCH, 8))
    q[0], q[1] = X1_MINUS_Q, X2_MINUS_Q
    dq = rng.normal(size=(N_BATCH, 8))
    dq[0], dq[1] = X1_MINUS_DQ, X2_MINUS_DQ
    u = rng.normal(size=(N_BATCH, 6))
    ddq = rng.normal(size=(N_BATCH, 8))
    return q, dq, u, ddq


def _as_tuple(x):
    if isinstance(x, tuple):
        return tuple(np.asarray(v) for v in x)
    return (np.asarray(x),)


METHOD_CALLS = {
    "mass_matrix": lambda m, q, dq, u, ddq, s: m.mass_matrix(q, s),
    "bias_forces": lambda m, q, dq, u, ddq, s: m.bias_forces(q, dq, s),
    "dynamics": lambda m, q, dq, u, ddq, s: m.dynamics(q, dq, s),
    "gravity_forces": lambda m, q, dq, u, ddq, s: m.gravity_forces(q, s),
    "accelerations": lambda m, q, dq, u, ddq, s: m.accelerations(q, dq, u, s),
    "energy": lambda m, q, dq, u, ddq, s: m.energy(q, dq, s),
    "ground_reaction_force": lambda m, q, dq, u, ddq, s: m.ground_reaction_force(q, dq, ddq, s),
    "mass_positions": lambda m, q, dq, u, ddq, s: m.mass_positions(q, s),
    "mass_jacobians": lambda m, q, dq, u, ddq, s: m.mass_jacobians(q, s),
    "swing_foot_position": lambda m, q, dq, u, ddq, s: m.swing_foot_position(q, s),
    "swing_foot_jacobian": lambda m, q, dq, u, ddq, s: m.swing_foot_jacobian(q, s),
    "swing_foot_velocity": lambda m, q, dq, u, ddq, s: m.swing_foot_velocity(q, dq, s),
    "swing_foot_acceleration_bias": lambda m, q, dq, u, ddq, s: m.swing_foot_acceleration_bias(q, dq, s),
    "com_position": lambda m, q, dq, u, ddq, s: m.com_position(q, s),
    "com_jacobian": lambda m, q, dq, u, ddq, s: m.com_jacobian(q, s),
    "skeleton": lambda m, q, dq, u, ddq, s: m.skeleton(q, s),
    "relabel": lambda m, q, dq, u, ddq, s: m.relabel(q, s),
    "impact": lambda m, q, dq, u, ddq, s: m.impact(q, dq, s),
}
STANCE_CHOICES = {"left": LEFT, "right": RIGHT, "int-2": 2, "mixed": MIXED}


@pytest.mark.parametrize("stance_id", list(STANCE_CHOICES))
@pytest.mark.parametrize("method", list(METHOD_CALLS))
def test_batched_equals_looped(method, stance_id):
    model = BipedModel(DISTINCT)
    call = METHOD_CALLS[method]
    stance = STANCE_CHOICES[stance_id]
    q, dq, u, ddq = _batch_data()
    batched = _as_tuple(call(model, q, dq, u, ddq, stance))
    per = list(stance if isinstance(stance, np.ndarray) else [stance] * N_BATCH)
    looped = [_as_tuple(call(model, q[i], dq[i], u[i], ddq[i], int(per[i]))) for i in range(N_BATCH)]
    for k, field in enumerate(batched):
        stacked = np.stack([np.asarray(r[k]) for r in looped])
        if method == "impact" and k == 3 and np.ndim(stance) == 0:
            # stance_plus of a scalar stance is one scalar for the whole batch.
            assert field.shape == () and np.all(stacked == field)
            continue
        assert field.shape == stacked.shape, (method, k, field.shape, stacked.shape)
        np.testing.assert_allclose(field, stacked, rtol=1e-12, atol=1e-12, err_msg=f"{method} field {k}")


@pytest.mark.parametrize("method", list(METHOD_CALLS))
def test_nd_batch_shape(method):
    model = BipedModel(DISTINCT)
    call = METHOD_CALLS[method]
    rng = np.random.default_rng(1112)
    q = rng.uniform(-0.5, 0.5, size=(2, 3, 8))
    dq = rng.normal(size=(2, 3, 8))
    u = rng.normal(size=(2, 3, 6))
    ddq = rng.normal(size=(2, 3, 8))
    stances = np.array([[1, 2, 2], [2, 1, 1]])
    for stance in (LEFT, stances):
        nd = _as_tuple(call(model, q, dq, u, ddq, stance))
        flat_stance = stance if np.ndim(stance) == 0 else stance.reshape(6)
        flat = _as_tuple(call(model, q.reshape(6, 8), dq.reshape(6, 8), u.reshape(6, 6),
                              ddq.reshape(6, 8), flat_stance))
        for a, b in zip(nd, flat):
            if a.ndim == 0:  # scalar stance_plus for a scalar stance
                assert a == b
                continue
            assert a.shape[:2] == (2, 3), (method, a.shape)
            np.testing.assert_allclose(a.reshape(b.shape), b, rtol=1e-12, atol=1e-12)


# ============================================================ 12. published states
FOOT_XY = {"x1_minus-left": (-0.156, 0.164), "x2_minus-right": (-0.283, -0.172)}


@pytest.mark.parametrize("case", list(PUBLISHED))
def test_published_states_touch_the_ground(case):
    q, dq, stance = PUBLISHED[case]
    model = BipedModel()
    foot = model.swing_foot_position(q, stance)
    assert abs(foot[2]) < 5e-4, foot
    np.testing.assert_allclose(foot[:2], FOOT_XY[case], rtol=0, atol=2e-3)
    vz = model.swing_foot_velocity(q, dq, stance)[2]
    assert vz < 0, vz
    # The independent FK agrees (guards against a self-consistent convention error).
    np.testing.assert_allclose(fk(q, stance, model.params).foot, foot, atol=1e-14)


# ==================================================================== 13. symmetry
def mirror_q(q):
    return S_MIRROR @ q


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_mirror_symmetry_with_symmetric_params(stance):
    model = BipedModel(BipedParams.symmetric())
    other = RIGHT if stance == LEFT else LEFT
    flip_y = np.diag([1.0, -1.0, 1.0])
    qs, dqs = random_states(1313 + int(stance), 5)
    for q, dq in zip(np.vstack([qs, X1_MINUS_Q]), np.vstack([dqs, X1_MINUS_DQ])):
        qm, dqm = mirror_q(q), S_MIRROR @ dq
        np.testing.assert_allclose(model.mass_positions(qm, other), model.mass_positions(q, stance) @ flip_y,
                                   rtol=0, atol=1e-14)
        np.testing.assert_allclose(model.swing_foot_position(qm, other),
                                   flip_y @ model.swing_foot_position(q, stance), rtol=0, atol=1e-14)
        D, H = model.dynamics(q, dq, stance)
        Dm, Hm = model.dynamics(qm, dqm, other)
        np.testing.assert_allclose(Dm, S_MIRROR @ D @ S_MIRROR, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Hm, S_MIRROR @ H, rtol=0, atol=1e-12)
        # The impact mirrors too: y and yaw change sign.
        r, rm = model.impact(q, dq, stance), model.impact(qm, dqm, other)
        np.testing.assert_allclose(rm.q_plus, S_MIRROR @ r.q_plus, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rm.dq_plus, S_MIRROR @ r.dq_plus, rtol=0, atol=1e-9)
        np.testing.assert_allclose(rm.impulse, r.impulse * [1, -1, 1, -1], rtol=0, atol=1e-9)
        assert rm.heading == pytest.approx(-r.heading, abs=1e-12)


@pytest.mark.parametrize("stance", STANCES, ids=STANCE_IDS)
def test_mirror_of_asymmetric_robot_is_the_mirrored_robot(stance):
    """Left support of p is the mirror of right support of p.mirrored() (legs swapped)."""
    p = DISTINCT
    model, mirrored = BipedModel(p), BipedModel(p.mirrored())
    other = RIGHT if stance == LEFT else LEFT
    flip_y = np.diag([1.0, -1.0, 1.0])
    qs, dqs = random_states(1314, 3)
    for q, dq in zip(qs, dqs):
        qm, dqm = mirror_q(q), S_MIRROR @ dq
        np.testing.assert_allclose(mirrored.mass_positions(qm, other), model.mass_positions(q, stance) @ flip_y,
                                   rtol=0, atol=1e-14)
        D, H = model.dynamics(q, dq, stance)
        Dm, Hm = mirrored.dynamics(qm, dqm, other)
        np.testing.assert_allclose(Dm, S_MIRROR @ D @ S_MIRROR, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Hm, S_MIRROR @ H, rtol=0, atol=1e-12)


def test_default_params_are_really_asymmetric():
    """Guard: with the Fig. 1 robot, the mirror relation must fail (legs differ)."""
    model = BipedModel()
    rng = np.random.default_rng(1315)
    q = rng.uniform(-0.5, 0.5, 8)
    D = model.mass_matrix(q, LEFT)
    Dm = model.mass_matrix(mirror_q(q), RIGHT)
    assert rel_err(Dm, S_MIRROR @ D @ S_MIRROR) > 1e-3
    pos = model.mass_positions(q, LEFT) @ np.diag([1.0, -1.0, 1.0])
    assert np.max(np.abs(model.mass_positions(mirror_q(q), RIGHT) - pos)) > 1e-4


# ================================================================== 14. bad input
def test_wrong_q_shape_names_expected_and_found():
    model = BipedModel()
    with pytest.raises(ValueError) as info:  # noqa: PT011 - the message is checked below
        model.mass_matrix(np.zeros(7), LEFT)
    msg = str(info.value)
    assert "(8,)" in msg and "(7,)" in msg, msg
    with pytest.raises(ValueError, match=r"\(5, 7\)"):
        model.dynamics(np.zeros((5, 7)), np.zeros((5, 7)), LEFT)
    with pytest.raises(ValueError, match=r"\(8,\)"):
        model.mass_positions(0.0, LEFT)


def test_wrong_dq_and_u_shapes():
    model = BipedModel()
    with pytest.raises(ValueError, match=r"\(9,\)"):
        model.dynamics(np.zeros(8), np.zeros(9), LEFT)
    with pytest.raises(ValueError, match=r"\(6,\)"):
        model.accelerations(np.zeros(8), np.zeros(8), np.zeros(5), LEFT)


@pytest.mark.parametrize("bad", [3, 0, -1, np.array([1, 3])], ids=["3", "0", "-1", "array-with-3"])
def test_bad_stance_raises(bad):
    model = BipedModel()
    q = np.zeros((2, 8)) if np.ndim(bad) else np.zeros(8)
    with pytest.raises(ValueError, match="stance"):
        model.mass_matrix(q, bad)
    with pytest.raises(ValueError, match="stance"):
        model.impact(q, q, bad)


def test_stance_array_of_wrong_shape_raises():
    with pytest.raises(ValueError, match="stance"):
        BipedModel().mass_matrix(np.zeros((3, 8)), np.array([1, 2]))


@pytest.mark.parametrize("bad", ["x", {"L1": 0.3}, 1.0], ids=["str", "dict", "float"])
def test_model_rejects_non_params(bad):
    with pytest.raises(TypeError):
        BipedModel(bad)


# ============================================================ 15. actuation matrix
def test_actuation_matrix():
    model = BipedModel()
    B = model.actuation_matrix
    assert B.shape == (8, 6)
    np.testing.assert_array_equal(B[:2], 0.0)
    np.testing.assert_array_equal(B[2:], np.eye(6))
    assert not B.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        B[0, 0] = 1.0
    np.testing.assert_array_equal(model.actuation_matrix[:2], 0.0)
