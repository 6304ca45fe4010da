"""Eq. 40-43 identities of the event-based controller, on random phase Jacobians, and the
closed loop on the shipped gait (slow)."""

from types import SimpleNamespace

import numpy as np
import pytest

from asym_biped_env.model.biped import N_U, Stance
from asym_biped_env.poincare import PhaseJacobians, spectral_radius
from controllers import EventBasedController, ZeroAction
from controllers.event_based import RankDeficientError


def _jacobians(rng, A_scale=1.5, rank=3):
    out = []
    for stance in (Stance.LEFT, Stance.RIGHT):
        A = A_scale * rng.standard_normal((3, 3))
        F = rng.standard_normal((3, N_U))
        if rank < 3:
            F[2] = F[0]  # rank 2
        out.append(PhaseJacobians(stance, A, F, 0.0))
    return tuple(out)


def _gait_stub():
    """Only ``z_star`` is read when the Jacobians are given."""
    return SimpleNamespace(z_star=lambda stance: np.zeros(3))


@pytest.mark.parametrize("m", [(4.0, 4.0), (2.0, 3.0), (1.5, 6.0)])
def test_paper_design_divides_rho_by_m1_m2(rng, m):
    jac = _jacobians(rng)
    ctrl = EventBasedController(_gait_stub(), m=m, design="paper", jacobians=jac)
    rho = spectral_radius(jac[1].A @ jac[0].A)
    assert ctrl.rho_open == pytest.approx(rho, rel=1e-12)
    assert ctrl.rho_closed == pytest.approx(rho / (m[0] * m[1]), rel=1e-6)  # Eq. 43


def test_paper_gain_gives_A_over_m(rng):
    jac = _jacobians(rng)
    ctrl = EventBasedController(_gait_stub(), m=(4.0, 2.5), design="paper", jacobians=jac)
    for j, m in zip(jac, ctrl.m):
        K = ctrl.gains[j.stance].K
        assert K.shape == (N_U, 3)
        np.testing.assert_allclose(j.A - j.F @ K, j.A / m, atol=1e-10)  # Eq. 42 with F F^+ = I


def test_target_rho_solves_for_m(rng):
    jac = _jacobians(rng, A_scale=3.0)
    ctrl = EventBasedController(_gait_stub(), target_rho=0.5, design="paper", jacobians=jac)
    assert ctrl.m[0] == ctrl.m[1]
    assert ctrl.rho_closed == pytest.approx(0.5, rel=1e-6)
    with pytest.raises(ValueError, match="target_rho"):
        EventBasedController(_gait_stub(), target_rho=0.9, jacobians=jac)


def test_robust_design_bounds_gains_and_beta(rng):
    jac = _jacobians(rng)
    # a badly conditioned F: one direction 1e-3 as strong
    jac = tuple(PhaseJacobians(j.stance, j.A, np.diag([1.0, 1.0, 1e-3]) @ j.F, 0.0) for j in jac)
    paper = EventBasedController(_gait_stub(), design="paper", jacobians=jac)
    robust = EventBasedController(_gait_stub(), design="robust", jacobians=jac, max_beta=0.2, regularization=0.05)
    k_paper = max(np.abs(g.K).max() for g in paper.gains.values())
    k_robust = max(np.abs(g.K).max() for g in robust.gains.values())
    assert k_robust < k_paper / 10
    beta = robust.beta(Stance.LEFT, np.array([0.5, -2.0, 3.0]))
    assert np.all(np.abs(beta) <= 0.2 + 1e-15)


def test_auto_regularization_is_the_largest_stable_one(rng):
    jac = _jacobians(rng)
    ctrl = EventBasedController(_gait_stub(), design="robust", jacobians=jac)  # regularization="auto"
    assert ctrl.rho_closed <= EventBasedController.AUTO_TARGET_RHO
    assert ctrl.regularization > 0
    looser = EventBasedController(_gait_stub(), design="robust", jacobians=jac,
                                  regularization=ctrl.regularization * 10 ** 0.1)
    assert looser.rho_closed > EventBasedController.AUTO_TARGET_RHO  # the next grid point is too loose
    paper = EventBasedController(_gait_stub(), design="paper", jacobians=jac)
    k = {c: max(np.abs(g.K).max() for g in c.gains.values()) for c in (ctrl, paper)}
    assert k[ctrl] < k[paper]


def test_rank_deficient_F_is_a_clear_error(rng):
    with pytest.raises(RankDeficientError, match="rank 2 < 3"):
        EventBasedController(_gait_stub(), design="robust", jacobians=_jacobians(rng, rank=2))


def test_beta_is_eq30(rng):
    jac = _jacobians(rng)
    ctrl = EventBasedController(_gait_stub(), design="paper", jacobians=jac)
    dz = rng.standard_normal(3)
    np.testing.assert_allclose(ctrl.beta(Stance.RIGHT, dz), -ctrl.gains[Stance.RIGHT].K @ dz)


def test_predict_single_and_batched(rng):
    jac = _jacobians(rng)
    scale = np.array([0.01, 0.05, 0.05])
    ctrl = EventBasedController(_gait_stub(), jacobians=jac, beta_scale=0.3, observation_scale=scale)
    obs = np.zeros((4, 5), np.float32)
    obs[:, :3] = rng.uniform(-1, 1, (4, 3))
    obs[[0, 2], 3] = 1.0  # next stance left
    obs[[1, 3], 4] = 1.0  # next stance right
    actions, state = ctrl.predict(obs)
    assert state is None and actions.shape == (4, N_U) and actions.dtype == np.float32
    for k in range(4):
        single, _ = ctrl.predict(obs[k])
        np.testing.assert_array_equal(single, actions[k])
        stance = Stance.LEFT if obs[k, 3] else Stance.RIGHT
        expected = np.clip(ctrl.beta(stance, obs[k, :3] * scale) / 0.3, -1, 1)
        np.testing.assert_allclose(actions[k], expected, rtol=1e-6, atol=1e-7)
    zero, _ = ZeroAction().predict(obs)
    assert zero.shape == (4, N_U) and not zero.any()
    with pytest.raises(ValueError, match=r"observations must have 5 entries"):
        ctrl.predict(np.zeros(3))


# ------------------------------------------------------------------------------- LQR
def test_periodic_lqr_with_equal_phases_is_the_discrete_are(rng):
    """Both phases alike: the periodic recursion settles on scipy's DARE solution."""
    from scipy.linalg import solve_discrete_are

    from asym_biped_env.event_design import periodic_lqr

    A = 1.5 * rng.standard_normal((3, 3))
    F = rng.standard_normal((3, N_U))
    Q, R = np.diag([1.0, 2.0, 3.0]), 0.5 * np.eye(N_U)
    K1, K2 = periodic_lqr((A, A), (F, F), Q, R)
    P = solve_discrete_are(A, F, Q, R)
    K = np.linalg.solve(R + F.T @ P @ F, F.T @ P @ A)
    np.testing.assert_allclose(K1, K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(K2, K, rtol=1e-8, atol=1e-10)


def test_lqr_gains_are_optimal_over_the_period(rng):
    """The two-phase gains satisfy the periodic Riccati equations, and perturbing either gain
    raises the cost of a closed-loop run from a random start (the gains are the minimisers)."""
    from asym_biped_env.event_design import periodic_lqr

    jac = _jacobians(rng)
    A, F = (jac[0].A, jac[1].A), (jac[0].F, jac[1].F)
    Q, R = np.diag([3.0, 1.0, 2.0]), 0.2 * np.eye(N_U)
    K1, K2 = periodic_lqr(A, F, Q, R)

    def cost(K1, K2, z0, periods=200):
        z, total = z0.copy(), 0.0
        for _ in range(periods):
            for a, f, k in ((A[0], F[0], K1), (A[1], F[1], K2)):
                beta = -k @ z
                z = a @ z + f @ beta
                total += z @ Q @ z + beta @ R @ beta
        return total

    z0 = rng.standard_normal(3)
    best = cost(K1, K2, z0)
    for _ in range(5):
        dK = 1e-3 * rng.standard_normal(K1.shape)
        assert cost(K1 + dK, K2, z0) > best
        assert cost(K1, K2 + dK, z0) > best


def test_lqr_design_stabilises_and_prices_beta(rng):
    jac = _jacobians(rng, A_scale=3.0)
    strong = EventBasedController(_gait_stub(), design="lqr", jacobians=jac, lqr_beta_weight=1e-4)
    weak = EventBasedController(_gait_stub(), design="lqr", jacobians=jac, lqr_beta_weight=10.0)
    assert strong.rho_open > 1.0
    assert strong.rho_closed < 1.0 and weak.rho_closed < 1.0
    k = {c: max(np.abs(g.K).max() for g in c.gains.values()) for c in (strong, weak)}
    assert k[weak] < k[strong]  # a dearer beta gives smaller gains
    # A_e is the product of the phases' closed loops, Eq. 40
    g1, g2 = strong.gains[Stance.LEFT], strong.gains[Stance.RIGHT]
    np.testing.assert_allclose(strong.A_closed, (g2.A - g2.F @ g2.K) @ (g1.A - g1.F @ g1.K), atol=1e-12)
    with pytest.raises(ValueError, match="lqr_beta_weight"):
        EventBasedController(_gait_stub(), design="lqr", jacobians=jac, lqr_beta_weight=0.0)


def test_lqr_accepts_a_rank_deficient_F(rng):
    """Eq. 42 needs F_v of full row rank; the LQR needs only a stabilisable pair."""
    jac = _jacobians(rng, A_scale=0.5, rank=2)
    with pytest.raises(RankDeficientError):
        EventBasedController(_gait_stub(), design="paper", jacobians=jac)
    ctrl = EventBasedController(_gait_stub(), design="lqr", jacobians=jac)
    assert ctrl.rho_closed < 1.0


def test_lqr_refuses_an_unstabilisable_pair():
    """An unstable direction no beta reaches: the recursion does not settle."""
    A = np.diag([2.0, 0.5, 0.5])
    F = np.zeros((3, N_U))
    F[1:, :2] = np.eye(2)
    jac = (PhaseJacobians(Stance.LEFT, A, F, 0.0), PhaseJacobians(Stance.RIGHT, A, F, 0.0))
    with pytest.raises(ValueError, match="stabilisable"):
        EventBasedController(_gait_stub(), design="lqr", jacobians=jac)
