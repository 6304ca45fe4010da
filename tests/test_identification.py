"""The robot identified from an impact, the LQR with integral action, and the reference that
uses both (``EventBasedController(design="identified")``)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env import load_gait
from asym_biped_env.event_design import integral_lqr, lqr_weights, periodic_lqr
from asym_biped_env.identification import (
    FIELDS,
    PRIOR_SPREAD,
    RATE_NOISE,
    Impact,
    identify_from_impact,
    identify_from_impacts,
    impact_rates,
    scaled_params,
)
from asym_biped_env.model import BipedModel, Stance
from asym_biped_env.poincare import parameter_sensitivity, pre_impact_state
from controllers import EventBasedController

BOX = np.array([0.01, 0.05, 0.05])  # the paper's perturbation


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def _relative(field: str, value: float) -> np.ndarray:
    dp = np.zeros(len(FIELDS))
    dp[FIELDS.index(field)] = value
    return dp


# ------------------------------------------------------------------ the impact's rates
def test_impact_rates_are_the_changed_robots_own_impact(gait):
    """The rates of a changed robot: its own pre-impact state on the gait's surface (its own
    guard) and its own impact map, built here from its parameters directly."""
    z = gait.z_star(Stance.RIGHT) + 0.5 * BOX
    params = replace(gait.params, L4=1.005 * gait.params.L4)
    model = BipedModel(params)
    q, dq, height = pre_impact_state(model, gait.phase(Stance.RIGHT), z[None])
    assert abs(height[0]) < 1e-12
    expected = model.impact(q, dq, Stance.RIGHT).dq_plus[0]
    np.testing.assert_allclose(impact_rates(gait, Stance.RIGHT, z, _relative("L4", 0.005))[0], expected, atol=1e-12)
    # the robot's half-percent longer thigh moves the rates by about 2 rad/s
    assert np.max(np.abs(expected - impact_rates(gait, Stance.RIGHT, z)[0])) > 1.0


def test_impact_rates_cannot_see_every_length_or_every_mass_scaled_alike(gait):
    """Dimensional analysis: the touchdown (foot height zero) and the impact map (Eq. 5) are
    homogeneous in the lengths and in the masses, so scaling all six lengths, or all five masses,
    alike leaves the rates after the impact unchanged (two directions no impact identifies),
    while one segment 1 % longer moves them by rad/s."""
    lengths = np.array([f in ("L1", "L2", "L3", "L4", "L5", "W") for f in FIELDS], float)
    z = gait.z_star(Stance.RIGHT) + np.array([0.005, 0.02, -0.03])
    rates = impact_rates(gait, Stance.RIGHT, z)
    for uniform in (0.01 * lengths, 0.05 * (1.0 - lengths)):
        np.testing.assert_allclose(impact_rates(gait, Stance.RIGHT, z, uniform), rates, rtol=0, atol=1e-9)
    assert np.max(np.abs(impact_rates(gait, Stance.RIGHT, z, _relative("L1", 0.01)) - rates)) > 1.0


def test_scaled_params_refuses_a_wrong_shape(gait):
    with pytest.raises(ValueError, match=r"relative_error must have shape \(11,\)"):
        scaled_params(gait.params, np.zeros(3))


@pytest.mark.parametrize("field, value", [("L4", 0.005), ("L1", -0.005), ("m3", 0.05)])
def test_identification_recovers_the_robots_own_orbit(gait, field, value):
    """From one impact at a perturbed state, the identified error puts the robot's own orbit
    (linearised) within 0.1 box of the true error's: the leg segments move it 0.7-1 box, the torso 0.2."""
    sens = parameter_sensitivity(gait)
    true = _relative(field, value)
    z = gait.z_star(Stance.RIGHT) + np.array([-0.7, 0.4, 0.9]) * BOX
    rates = impact_rates(gait, Stance.RIGHT, z, true)[0]
    found = identify_from_impact(gait, Stance.RIGHT, z, rates)
    for stance in (Stance.LEFT, Stance.RIGHT):
        shift, estimate = sens.orbit_shift(true)[stance], sens.orbit_shift(found)[stance]
        assert np.max(np.abs(estimate - shift) / BOX) < 0.1, (stance, estimate / BOX, shift / BOX)


def test_identification_of_the_gaits_robot_is_zero_and_clipped_rates_are_ignored(gait):
    z = gait.z_star(Stance.LEFT) + np.array([0.3, -0.8, 0.2]) * BOX
    rates = impact_rates(gait, Stance.LEFT, z)[0]
    np.testing.assert_allclose(identify_from_impact(gait, Stance.LEFT, z, rates), 0.0, atol=1e-9)
    true = _relative("L2", 0.005)
    rates = impact_rates(gait, Stance.LEFT, z, true)[0]
    valid = np.ones(8, bool)
    valid[3] = False
    corrupted = rates.copy()
    corrupted[3] += 50.0  # what a clipped observation would report is not the rate
    np.testing.assert_allclose(identify_from_impact(gait, Stance.LEFT, z, corrupted, valid),
                               identify_from_impact(gait, Stance.LEFT, z, rates, valid), atol=1e-12)


def test_identification_with_two_rates_clipped_stays_near_the_robot(gait):
    """A robot 1 % off in every field, seen at one impact with two of its eight rates clipped (as
    half of the param_noise 0.01 starts show it): full Gauss-Newton steps from dp = 0 overshoot
    to the prior's bounds (a leg-length difference of 4 %); the halved steps find the robot's
    1.78 % within 0.05 % and only ever lower the MAP objective."""
    true = np.array([0.0039, 0.0063, -0.0031, -0.0091, 0.0014, -0.0071, 0.0044, -0.0031, -0.0009, 0.0095, 0.0056])
    z = gait.z_star(Stance.RIGHT) + np.array([0.006876, 0.005511, 0.044162])
    valid = np.ones(8, bool)
    valid[[3, 6]] = False
    seen = Impact(Stance.RIGHT, z, impact_rates(gait, Stance.RIGHT, z, true)[0], valid)

    def objective(dp):
        residual = (seen.rates - impact_rates(gait, Stance.RIGHT, z, dp)[0])[valid]
        return residual @ residual / RATE_NOISE**2 + np.sum((dp / PRIOR_SPREAD) ** 2)

    def leg_difference(dp):
        return dp[0] + dp[1] - dp[3] - dp[4]

    values = [objective(identify_from_impacts(gait, [seen], iterations=k)) for k in range(4)]
    assert all(b <= a for a, b in itertools.pairwise(values)), values
    for iterations in (3, 8):
        found = identify_from_impacts(gait, [seen], iterations=iterations)
        assert abs(leg_difference(found) - leg_difference(true)) < 5e-4, (iterations, leg_difference(found))


def test_identification_from_several_impacts_stacks_their_rates(gait):
    """Two impacts of one robot, one per phase and at other states: their joint estimate explains
    both impacts' rates better than either impact's own estimate does, and finds the changed
    fields; one impact alone is identify_from_impact; no impact is refused."""
    true = _relative("L1", 0.006) + _relative("L5", -0.004) + _relative("m3", 0.03)
    seen = []
    for stance, offset in ((Stance.RIGHT, [-0.7, 0.4, 0.9]), (Stance.LEFT, [0.5, -0.6, 0.3])):
        z = gait.z_star(stance) + np.array(offset) * BOX
        seen.append(Impact(stance, z, impact_rates(gait, stance, z, true)[0]))

    def misfit(dp):
        return sum(np.sum((impact_rates(gait, i.stance, i.z, dp)[0] - i.rates) ** 2) for i in seen)

    alone = [identify_from_impacts(gait, [i]) for i in seen]
    both = identify_from_impacts(gait, seen)
    assert misfit(both) < min(misfit(a) for a in alone)
    np.testing.assert_array_equal(identify_from_impacts(gait, seen[:1], iterations=3),
                                  identify_from_impact(gait, Stance.RIGHT, seen[0].z, seen[0].rates))
    # and the stack finds the robot: the leg segments within 0.05 %, the torso's 3 % within 1 %
    np.testing.assert_allclose(both[[0, 4]], true[[0, 4]], atol=5e-4)
    assert abs(both[8] - true[8]) < 0.01
    with pytest.raises(ValueError, match="at least one impact"):
        identify_from_impacts(gait, [])
    # from the first impact's estimate: zero iterates give the start back; the first explains both
    # impacts better than it
    first = alone[0]
    np.testing.assert_array_equal(identify_from_impacts(gait, seen, iterations=0, start=first), first)
    assert misfit(identify_from_impacts(gait, seen, iterations=1, start=first)) < misfit(first)
    np.testing.assert_allclose(identify_from_impacts(gait, seen, start=first)[[0, 4]], true[[0, 4]], atol=5e-4)


def test_the_identifying_reference_reads_the_impact_an_observation_shows(identified):
    """observed_impacts gives back the env's own z and the plant's joint rates after the impact
    (those the observation did not clip)."""
    env = gym.make("AsymBiped-v0", observe_impact=True, plant_params={"L4": 0.2765})
    bound = identified.bind(env.unwrapped.config)
    obs, info = env.reset(seed=2)
    ended, z, rates, valid = bound.observed_impacts(obs)
    assert ended == [Stance.RIGHT] and valid.sum() >= 6
    np.testing.assert_allclose(z[0], info["z"], rtol=1e-6, atol=1e-7)
    walkers = env.unwrapped._walkers
    np.testing.assert_allclose(rates[0][valid[0]], walkers.dq_plus[0][valid[0]], rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="observe_impact=True"):
        EventBasedController.from_env(gym.make("AsymBiped-v0")).observed_impacts(obs)


# ------------------------------------------------------------------ integral action
def test_integral_lqr_is_offset_free_on_the_linear_maps(gait, rng):
    """On the linearised phase maps with a constant unknown error d_v added to each step's end,
    the proportional LQR settles at an offset; with integral action the section state goes to 0."""
    controller = EventBasedController(gait)
    (j1, j2) = controller.jacobians
    Q, R = lqr_weights(0.01)
    K = integral_lqr((j1.A, j2.A), (j1.F, j2.F), Q, R, 1.0)
    P = periodic_lqr((j1.A, j2.A), (j1.F, j2.F), Q, R)
    d = (0.3 * BOX * rng.standard_normal(3), 0.3 * BOX * rng.standard_normal(3))

    def settle(integral: bool) -> list[np.ndarray]:
        z, sums, ends = np.zeros(3), [np.zeros(3), np.zeros(3)], []
        for _ in range(1500):
            ends = []
            for v, (jac, k) in enumerate(zip((j1, j2), K if integral else P)):
                beta = -k @ (np.concatenate([z, *sums]) if integral else z)
                z = jac.A @ z + jac.F @ beta + d[v]
                sums[v] = sums[v] + z
                ends.append(z)
        return ends

    assert max(np.max(np.abs(z) / BOX) for z in settle(integral=False)) > 1e-3
    assert max(np.max(np.abs(z) / BOX) for z in settle(integral=True)) < 1e-9
    with pytest.raises(ValueError, match="integral_weight must be positive"):
        integral_lqr((j1.A, j2.A), (j1.F, j2.F), Q, R, 0.0)


# ------------------------------------------------------------------ the identifying reference
def _walk(env, controller, seeds, steps):
    """Steps walked from each seed's start (at most ``steps``)."""
    walked = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        state, count = None, 0
        while count < steps:
            action, state = controller.predict(obs, state)
            obs, _, terminated, _, _ = env.step(action)
            if terminated:
                break
            count += 1
        walked.append(count)
    return walked


@pytest.fixture(scope="module")
def identified(gait):
    env = gym.make("AsymBiped-v0", observe_impact=True)
    return EventBasedController.from_env(env, design="identified")


def test_the_identifying_reference_walks_a_robot_the_lqr_does_not(gait, identified):
    """A thigh half a percent longer: the LQR slips within two steps from every start here, the
    identifying reference walks them all 20 steps (100 episodes: 80 % of 50 steps)."""
    plant = replace(gait.params, L4=1.005 * gait.params.L4)
    env = gym.make("AsymBiped-v0", observe_impact=True, plant_params=plant)
    lqr = EventBasedController.from_env(env)
    seeds = [1, 2, 3]
    assert max(_walk(env, lqr, seeds, 20)) <= 2
    assert _walk(env, identified.bind(env.unwrapped.config), seeds, 20) == [20] * 3


def test_the_identifying_reference_walks_the_gaits_robot_to_its_orbit(identified):
    """On the gait's robot it identifies nothing and returns to the orbit, more slowly than the
    LQR: its integral mode contracts by rho_closed (0.98) per cycle (measured: 1.3e-3 after 50 steps)."""
    env = gym.make("AsymBiped-v0", observe_impact=True)
    identified = identified.bind(env.unwrapped.config)
    obs, _ = env.reset(seed=0)
    state, deviations = None, []
    for _ in range(50):
        action, state = identified.predict(obs, state)
        obs, _, terminated, _, info = env.step(action)
        assert not terminated, info["failure"]
        deviations.append(np.max(np.abs(obs[:3])))  # scaled deviation
    assert deviations[-1] < 3e-3 and deviations[-1] < 0.5 * deviations[10]
    assert 0.9 < identified.rho_closed < 1.0
    assert state.shape == (18,)
    np.testing.assert_allclose(state[:11], 0.0, atol=1e-6)  # nothing to identify on the gait's robot


def test_the_identifying_reference_keeps_a_memory_per_robot(identified):
    env = gym.make("AsymBiped-v0", observe_impact=True)
    identified = identified.bind(env.unwrapped.config)
    obs, _ = env.reset(seed=4)
    batch = np.stack([obs, obs])
    actions, state = identified.predict(batch)
    assert state.shape == (2, 18) and np.all(state[:, 11] == 1.0)
    np.testing.assert_array_equal(actions[0], actions[1])
    later, _ = identified.predict(batch, state)  # the same impact again: the sum of deviations grows
    fresh, _ = identified.predict(batch, state, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(fresh[0], actions[0])
    np.testing.assert_array_equal(fresh[1], later[1])
    assert not np.array_equal(later[0], actions[0])


def test_the_identifying_reference_refuses_an_env_without_the_impact(gait, identified):
    with pytest.raises(ValueError, match="observe_impact=True"):
        EventBasedController.from_env(gym.make("AsymBiped-v0"), design="identified")
    with pytest.raises(ValueError, match="use predict"):
        identified.beta(Stance.LEFT, gait.z_star(Stance.RIGHT))
    with pytest.raises(ValueError, match="integral_weight must be positive"):
        EventBasedController(gait, design="identified", integral_weight=-1.0)
    env = gym.make("AsymBiped-v0", observe_impact=True)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"state must have shape \(1, 18\)"):
        identified.bind(env.unwrapped.config).predict(obs, np.zeros(15))
