"""Property-based tests (hypothesis) of :class:`BipedModel`, each against an independent oracle.

* relabeling twice is the identity (the relabeling's own algebra, Sect. 2.2);
* energy conservation of the unforced dynamics ``D(q) ddq = -H(q, dq)``, integrated here by
  ``scipy.integrate.solve_ivp``, with the energies computed here from the mass positions,
  their Jacobians and the masses of ``BipedParams`` (not from ``BipedModel.energy``);
* a batch of robots equals the same robots one by one, bitwise;
* at impact, the change of the five masses' linear momentum is the reported ground impulse.

The random states lie in the box of the shipped default gait (``Q_LOW`` .. ``Q_HIGH``,
``DQ_HALF`` below). Each docstring gives the worst error measured over thousands of random
draws (many on the box's faces, where hypothesis likes to look) at the time of writing; the
tolerances are 10-20x that.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from asym_biped_env.gait.io import load_gait
from asym_biped_env.model import BipedModel, Stance
from asym_biped_env.params import BipedParams

LEFT, RIGHT = Stance.LEFT, Stance.RIGHT
MODEL = BipedModel()
PARAMS = MODEL.params
EZ = np.array([0.0, 0.0, 1.0])

# The box of the random states. The shipped default gait's two steps (recorded at 1 ms) span
#   q  from (-0.36, -0.06, 0.08, -2.18, -0.05, -0.01, -1.57, 0.16)
#      to   ( 0.09,  0.10, 0.71, -0.23,  0.23,  0.22, -0.23, 0.83) rad,
#   dq from (-2.6, -0.6, -2.2, -16.4, -1.2, -1.2, -19.5, -5.6)
#      to   ( 0.3,  0.6,  3.3,   5.7,  3.0,  3.1,   4.9,  7.5) rad/s (the peaks right after impact).
# The box is that range widened by 0.3 rad on each side for q, and for dq the symmetric box
# of the largest rate of each joint (rounded up): every walking state is inside, and q1, q2
# stay well inside (-pi/2, pi/2), where the ZYX angles of the relabeling are unique.
Q_LOW = np.array([-0.66, -0.36, -0.22, -2.48, -0.35, -0.31, -1.87, -0.14])
Q_HIGH = np.array([0.39, 0.40, 1.01, 0.07, 0.53, 0.52, 0.07, 1.13])
DQ_HALF = np.array([3.0, 1.0, 3.5, 17.0, 3.5, 3.5, 20.0, 8.0])

SETTINGS = dict(deadline=None, database=None)


def unit_box(n=8):
    """n floats in [0, 1]: the strategy the states are scaled from."""
    return arrays(np.float64, n, elements=st.floats(0.0, 1.0, allow_nan=False, allow_infinity=False))


def configuration(u):
    return Q_LOW + u * (Q_HIGH - Q_LOW)


def velocity(u):
    return (2.0 * u - 1.0) * DQ_HALF


stances = st.sampled_from([LEFT, RIGHT])


def chain_masses(params: BipedParams, stance) -> np.ndarray:
    """The five masses in the model's point order (stance shin, stance thigh, torso, swing
    thigh, swing shin), from the parameters: the left leg is m1, m2, the right leg m4, m5."""
    p = params
    if int(stance) == LEFT:
        return np.array([p.m1, p.m2, p.m3, p.m4, p.m5])
    return np.array([p.m5, p.m4, p.m3, p.m2, p.m1])


def energies(q, dq, stance, model=MODEL):
    """(kinetic, potential) from the positions and Jacobians of the five point masses:
    T = 1/2 sum m_i |J_i dq|^2, V = g sum m_i z_i."""
    positions, jacobians = model.points_and_jacobians(q, stance)
    m = chain_masses(model.params, stance)
    v = jacobians[:5] @ dq
    return 0.5 * np.sum(m * np.sum(v * v, axis=1)), model.params.g * np.sum(m * positions[:5, 2])


# =========================================================================== relabeling
def relabel_twice_errors(q, stance):
    """(max |rho(rho(q)) - q|, |psi_1 + psi_2| (mod 2 pi), cos a) of the configuration
    relabeling rho, a = rho(q)[0] the pitch of the old swing shin."""
    q_plus, psi_1 = MODEL.relabel(q, stance)
    q_back, psi_2 = MODEL.relabel(q_plus, Stance(stance).other)
    return np.max(np.abs(q_back - q)), abs(np.angle(np.exp(1j * (psi_1 + psi_2)))), np.cos(q_plus[0])


def relabel_jacobian(q, stance, h=1e-6):
    """d rho / dq (8, 8) by central differences of the model's relabel (rho is smooth away
    from the ZYX gimbal lock of the swing shin, |q1+| = pi/2)."""
    cols = []
    for j in range(8):
        e = np.zeros(8)
        e[j] = h
        cols.append((MODEL.relabel(q + e, stance)[0] - MODEL.relabel(q - e, stance)[0]) / (2 * h))
    return np.array(cols).T


@settings(max_examples=300, **SETTINGS)
@given(u=unit_box(), stance=stances)
def test_relabel_twice_is_the_identity(u, stance):
    """Relabeling twice gives back the configuration, and the second heading undoes the first.

    rho(q) = (a, b, q8, ..., q3) with R5(q) = Rz(psi) Ry(a) Rx(b) the swing shin's frame. The
    new chain rebuilds the old frames turned by Rz(-psi) and in reverse order, so the new
    swing shin frame is Rz(-psi) R1(q) = Rz(-psi) Ry(q1) Rx(q2): its ZYX angles are (-psi, q1,
    q2), and rho(rho(q)) = q exactly (for |q1|, |q2| < pi/2), with headings psi_2 = -psi_1.
    The heading dropped by the first relabeling does not spoil the identity: it is a turn
    about the vertical, which the pitch and roll angles a, b do not see. (The stance argument
    only validates: the relabeling is the same in both phases.)

    The heading psi itself is ill-conditioned near the ZYX gimbal lock of the swing shin
    (a -> +-pi/2, which the box reaches: cos a down to 4e-4): its rounding error grows like
    eps / cos a, so psi is checked scaled by cos a. q is not affected (its second
    decomposition is of R1, far from the lock).

    Oracle: the identity. Measured worst (2 x 10^6 draws, half of the coordinates on the
    box's faces): 8.9e-16 rad in q; |psi_1 + psi_2| cos a 8.9e-16 (|psi_1 + psi_2| up to
    1.2e-13 at cos a = 1e-3, 1.3e-15 where cos a > 0.3).
    """
    q = configuration(u)
    err_q, err_psi, cos_a = relabel_twice_errors(q, stance)
    assert err_q < 1e-14, err_q
    assert err_psi * cos_a < 1e-14, (err_psi, cos_a)


def relabel_back_velocity_error(dq_perturbation, stance, gait=None):
    """max |J_rho(q+) dq+ - dq_e+[joints]| at the impact of a perturbed pre-impact state."""
    q, dq = pre_impact(dq_perturbation, stance, gait)
    res = MODEL.impact(q, dq, stance)
    back = relabel_jacobian(res.q_plus, res.stance_plus) @ res.dq_plus
    return np.max(np.abs(back - res.dq_extended_plus[4:])), np.max(np.abs(res.dq_plus))


@settings(max_examples=100, **SETTINGS)
@given(u=unit_box(), stance=stances)
def test_velocity_relabel_twice_is_the_identity(u, stance):
    """The post-impact velocities, relabeled back, are the old labels' joint rates.

    The impact relabels the post-impact rates dq_e+ = [x, y, z, q0, q1..q8]' (old labels) to
    dq+ = J_rho(q-) dq_e+[4:] (the pitch and roll rates of the new stance shin, the joints
    reversed; the base and heading rates are dropped, as the heading is, and the ZYX angles
    a, b do not depend on q0). Relabeling back is the derivative of rho at q+: since
    rho(rho(q)) = q, J_rho(q+) J_rho(q-) = I, so J_rho(q+) dq+ must be dq_e+[4:]. The full
    pre-impact dq is not recovered (the impact changes the rates, and dq0 and the base rates
    are not in dq+): this is the strongest velocity statement the relabeling makes.

    Oracle: central differences (h = 1e-6) of the model's configuration relabeling, not the
    kernel's angular-velocity formula. Measured worst (8000 draws): 5.6e-9 rad/s, on rates up
    to 33 rad/s (the differences' rounding error, about 1e-16 / h x |dq+|).
    """
    err, _ = relabel_back_velocity_error(0.5 * (2.0 * u - 1.0), stance)
    assert err < 1e-7, err


# ====================================================================== energy
def energy_drift(q0, dq0, stance, horizon=0.05):
    """(max |E(t) - E(0)| / E(0) on 11 times in [0, horizon], max of |T - 1/2 dq^T D dq| /
    (1/2 |dq|^T |D| |dq|) over them) of the unforced dynamics D ddq = -H from (q0, dq0). The
    second is relative to the sum of the magnitudes of the terms of dq^T D dq, the scale of
    its rounding error."""
    def rhs(t, y):
        D, H = MODEL.dynamics(y[:8], y[8:], stance)
        return np.concatenate([y[8:], np.linalg.solve(D, -H)])

    t_eval = np.linspace(0.0, horizon, 11)
    sol = solve_ivp(rhs, (0.0, horizon), np.concatenate([q0, dq0]), method="DOP853", rtol=1e-10, atol=1e-10,
                    t_eval=t_eval)
    assert sol.status == 0, sol.message
    E, dT = [], []
    for y in sol.y.T:
        q, dq = y[:8], y[8:]
        T, V = energies(q, dq, stance)
        E.append(T + V)
        D = MODEL.mass_matrix(q, stance)
        scale = 0.5 * np.abs(dq) @ np.abs(D) @ np.abs(dq)  # zero at rest, where T must be exactly 0
        dT.append(abs(T - 0.5 * dq @ D @ dq) / scale if scale > 0 else abs(T))
    E = np.array(E)
    assert E[0] > 0  # V > 0: the masses are above the stance foot in the whole box
    return np.max(np.abs(E - E[0])) / E[0], max(dT)


@settings(max_examples=60, **SETTINGS)
@given(u=unit_box(), w=unit_box(), stance=stances)
def test_unforced_dynamics_conserve_energy(u, w, stance):
    """With zero torque, kinetic + potential energy is constant along D(q) ddq = -H(q, dq).

    0.05 s by DOP853 (rtol 1e-10, atol 1e-10) from states in the gait's box (velocities up to
    20 rad/s, total energies 27-175 J). The energies are computed here, from the mass positions and
    Jacobians of ``points_and_jacobians`` and the masses of the parameters; the kinetic energy
    must also equal 1/2 dq^T D dq (a second oracle, on the mass matrix).

    Measured worst (3000 draws): relative drift |E(t) - E(0)| / E(0) 5.0e-10 (absolute 3.3e-8
    J, at E(0) = 175 J); |T - 1/2 dq^T D dq| 1.3e-15 of 1/2 |dq|^T |D| |dq| (absolute 1.7e-11 J).
    """
    drift, dT = energy_drift(configuration(u), velocity(w), stance)
    assert drift < 5e-9, drift
    assert dT < 2e-14, dT


# ============================================================== batch == single
def batch_state(seed, n):
    rng = np.random.default_rng(seed)
    q = configuration(rng.uniform(size=(n, 8)))
    dq = velocity(rng.uniform(size=(n, 8)))
    stance = rng.choice([1, 2], size=n)
    return q, dq, stance


@settings(max_examples=30, **SETTINGS)
@given(seed=st.integers(0, 2**32 - 1), n=st.sampled_from([2, 5, 63, 64, 97]), mixed=st.booleans())
def test_batch_equals_single_robots(seed, n, mixed):
    """A batch of n robots (one phase, or mixed phases) gives bitwise the numbers of n single
    calls: dynamics, points_and_jacobians, relabel and impact. Batches of 64 robots and more
    run in parallel threads (``_jit.SERIAL_BATCH``), smaller ones on the calling thread.

    Oracle: the one-robot calls. Measured worst: 0 (bitwise equal).
    """
    q, dq, stance = batch_state(seed, n)
    if not mixed:
        stance = np.full(n, stance[0])
    arg = stance if mixed else int(stance[0])
    D, H = MODEL.dynamics(q, dq, arg)
    pos, jac = MODEL.points_and_jacobians(q, arg)
    q_rel, psi_rel = MODEL.relabel(q, arg)
    imp = MODEL.impact(q, dq, arg)
    assert D.shape == (n, 8, 8) and pos.shape == (n, 6, 3) and imp.impulse.shape == (n, 4)
    for i in range(n):
        s = int(stance[i])
        Di, Hi = MODEL.dynamics(q[i], dq[i], s)
        np.testing.assert_array_equal(D[i], Di)
        np.testing.assert_array_equal(H[i], Hi)
        pi, ji = MODEL.points_and_jacobians(q[i], s)
        np.testing.assert_array_equal(pos[i], pi)
        np.testing.assert_array_equal(jac[i], ji)
        qr, pr = MODEL.relabel(q[i], s)
        np.testing.assert_array_equal(q_rel[i], qr)
        assert psi_rel[i] == pr
        one = MODEL.impact(q[i], dq[i], s)
        np.testing.assert_array_equal(imp.q_plus[i], one.q_plus)
        np.testing.assert_array_equal(imp.dq_plus[i], one.dq_plus)
        np.testing.assert_array_equal(imp.impulse[i], one.impulse)
        np.testing.assert_array_equal(imp.dq_extended_plus[i], one.dq_extended_plus)
        assert imp.heading[i] == one.heading
        assert int(np.broadcast_to(imp.stance_plus, (n,))[i]) == int(one.stance_plus) == 3 - s


# ============================================================== impact momentum
@functools.cache
def default_gait():
    return load_gait("default", params=PARAMS)  # refuses a gait of other parameters


def pre_impact(dq_perturbation, stance, gait=None):
    """The shipped gait's pre-impact state of ``stance`` with its rates perturbed: the swing
    foot stays on the ground (q is the gait's)."""
    gait = default_gait() if gait is None else gait
    return np.array(gait.q_minus[stance]), np.array(gait.dq_minus[stance]) + dq_perturbation


def momentum_change_error(dq_perturbation, stance):
    """(max |Delta P - F|, |F|, foot height) at the impact of a perturbed pre-impact state:
    Delta P = sum m_i (v_i+ - v_i-) of the five masses, F = impulse[:3] on the striking foot."""
    q, dq = pre_impact(dq_perturbation, stance)
    res = MODEL.impact(q, dq, stance)
    positions, jacobians = MODEL.points_and_jacobians(q, stance)
    m = chain_masses(PARAMS, stance)
    p, J = positions[:5], jacobians[:5]
    v_minus = J @ dq
    # Post-impact velocities in the old frame from dq_e+ = [x, y, z, q0, q1..q8]' at q0 = 0:
    # the base moves (the old stance foot lifts off), the heading turns about e_z.
    dq_e = res.dq_extended_plus
    v_plus = dq_e[:3] + np.cross(dq_e[3] * EZ, p) + J @ dq_e[4:]
    dP = np.sum(m[:, None] * (v_plus - v_minus), axis=0)
    F = res.impulse[:3]
    return np.max(np.abs(dP - F)), np.max(np.abs(F)), positions[5, 2]


@settings(max_examples=200, **SETTINGS)
@given(u=unit_box(), stance=stances)
def test_impact_momentum_change_is_the_ground_impulse(u, stance):
    """Impulse-momentum at impact: the five masses' linear momentum changes by the ground
    impulse on the striking (new stance) foot, in x, y and z.

    The pre-impact state is the shipped gait's x^- of each stance, swing foot on the ground,
    with every rate perturbed by up to +-0.5 rad/s (q unchanged, so the foot stays down). The
    old stance foot lifts off (it carries no impulse), so the striking foot's is the only
    external impulse; ``impulse[:3]`` is in the old stance frame, as the velocities computed
    here from ``dq_extended_plus`` and the mass Jacobians. Oracle: Newton's law on the masses.
    Measured worst (9000 draws): 1.2e-14 N s, on impulses of 0.06-1.3 N s (largest component).
    """
    err, F, foot_z = momentum_change_error(0.5 * (2.0 * u - 1.0), stance)
    assert abs(foot_z) < 1e-12, foot_z
    assert F > 0.03  # a real impact (the smallest measured is 0.06 N s)
    assert err < 2e-13, err
