"""The planning reference (``EventBasedController(design="predictive")``, controllers.predictive),
the beta sequences it scores (hybrid.walk) and the post-impact state it plans from."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.hybrid.section import post_impact_state, pre_impact_state
from asym_biped_env.hybrid.walk import FAILED_STEP, step_violations, walk_sequences
from asym_biped_env.model import Stance
from controllers import EventBasedController
from controllers.predictive import (
    MARGIN,
    MemoryLayout,
    PlanningModel,
    choose_beta,
    cross_entropy_plan,
    predictive_state_size,
)


@pytest.fixture(scope="module")
def env():
    return gym.make("AsymBiped-v0", observe_impact=True, param_noise=0.01)


@pytest.fixture(scope="module")
def predictive(env):
    return EventBasedController.from_env(env, design="predictive")


@pytest.fixture(scope="module")
def setting(env, predictive):
    """The gait, the env's step limits and action box, the gait's robot as a planning model, and
    its post-impact state at z_2*."""
    config = env.unwrapped.config
    gait = config.loaded_gait
    own = PlanningModel.of(gait, gait.params, predictive.identifying.sensitivity)
    return gait, config.step_options(), config.beta_scale, own, own.post_impact(Stance.RIGHT, gait.z_star(Stance.RIGHT))


def test_post_impact_state_is_the_impact_of_the_pre_impact_state(setting):
    gait, _, _, own, (_, dq_plus) = setting
    z = gait.z_star(Stance.RIGHT)[None] + np.array([[0.01, 0.05, -0.05], [0.0, 0.0, 0.0]])
    q, dq, _ = pre_impact_state(own.model, gait.phase(Stance.RIGHT), z)
    impact = own.model.impact(q, dq, Stance.RIGHT)
    both = post_impact_state(own.model, gait.phase(Stance.RIGHT), z)
    np.testing.assert_array_equal(both.q_plus, impact.q_plus)
    np.testing.assert_allclose(both.dq_plus[1], dq_plus[0], rtol=0, atol=1e-9)  # a batch of 2 against 1


def test_step_violations_is_a_relaxation_of_the_envs_limits(setting):
    """A sequence the env walks has violations <= 0; the box holds sequences that break a limit
    (> 0) and steps that fail even with the limits off, which mark the rest of their sequence."""
    gait, options, scale, own, (q_plus, dq_plus) = setting
    betas = np.random.default_rng(3).uniform(-scale, scale, (16, 2, 6))
    betas[0] = 0.0
    betas[1] = -scale  # every joint's beta at the box's edge
    violation, z = step_violations(own.model, gait, options, q_plus, dq_plus, betas)
    walked = np.zeros(len(betas), int)
    for k, rows, _, held in walk_sequences(own.model, gait, options, q_plus, dq_plus, betas):
        walked[rows[held]] = k + 1
    assert walked[0] == 2 and violation[0].max() < -MARGIN
    assert np.all(violation[walked == 2] <= 0) and np.all(np.isfinite(z[walked == 2]))
    assert 0 < violation[1, 0] < 10 and violation[1, 1] == 10 + 2 - 1 and np.all(np.isnan(z[1, 1]))


def test_the_plan_takes_the_law_where_it_holds_and_searches_where_it_does_not(setting):
    """On the gait's robot from z_2* the own-orbit law's plan holds and is taken (beta ~ 0); from a
    plan at the box's edge the search returns a plan no worse than its starts, within the limits."""
    gait, options, scale, own, (q_plus, dq_plus) = setting
    assert own.own_orbit and np.allclose(own.target[Stance.RIGHT], gait.z_star(Stance.RIGHT), atol=1e-5)
    rng = np.random.default_rng(0)
    beta, plan, how = choose_beta(own, options, q_plus, dq_plus, Stance.LEFT, gait.z_star(Stance.RIGHT), None, 2,
                                  scale, rng)
    assert how == "law" and plan is None and np.max(np.abs(beta)) < 1e-3
    starts = [np.full((2, 6), -scale), np.zeros((2, 6))]
    found, worst, _ = cross_entropy_plan(own, options, q_plus, dq_plus, Stance.LEFT, starts, scale, rng,
                                         population=8, generations=2)
    cost = own.score(options, q_plus, dq_plus, Stance.LEFT, np.array([*starts, found]))[0]
    assert cost[2] <= cost.min() + 1e-12 and worst < 0


class _CountingModel(PlanningModel):
    """A planning model that counts the batches it scores (one per generation of a search)."""

    def score(self, *args, **kwargs):
        object.__setattr__(self, "scored", getattr(self, "scored", 0) + 1)
        return super().score(*args, **kwargs)


def test_a_search_that_holds_stops_early_and_a_hopeless_one_does_not_restart(setting):
    """From the gait's robot at z_2* the law's plan holds: with patience 2 the search scores its
    starts and at most 3 generations (not 10). Walking backwards (the rates reversed) every step
    fails even with the limits off: it stops after its 3 generations, without the 6 of its two
    restarts, and returns a plan that fails (violation >= FAILED_STEP)."""
    gait, options, scale, own, (q_plus, dq_plus) = setting
    counting = _CountingModel(own.model, own.gait, own.target, own.law)
    law = counting.law_plan(Stance.LEFT, gait.z_star(Stance.RIGHT), 2, scale)
    _, worst, _ = cross_entropy_plan(counting, options, q_plus, dq_plus, Stance.LEFT, [law], scale,
                                     np.random.default_rng(0), population=8, generations=10, patience=2)
    assert worst < -MARGIN and counting.scored <= 1 + 3
    backwards = _CountingModel(own.model, own.gait, own.target, own.law)
    _, worst, _ = cross_entropy_plan(backwards, options, q_plus, -dq_plus, Stance.LEFT, [law], scale,
                                     np.random.default_rng(0), population=8, generations=3)
    assert worst >= FAILED_STEP and backwards.scored == 1 + 3


def _episode(env, policy, seed, steps):
    obs, _ = env.reset(seed=seed)
    state, walked, actions = None, 0, []
    while walked < steps:
        action, state = policy.predict(obs, state)
        actions.append(action)
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            return walked, info["failure"], state, actions
        walked += 1
    return walked, None, state, actions


def test_the_predictive_reference_walks_a_robot_the_identifying_one_does_not(env, predictive):
    """param_noise 0.01, episode 15 (its leg-length difference moved 1.8 %, two of its first
    impact's rates clipped): the identifying reference slips in its first two steps; the
    predictive one walks it (measured: 50 steps), here 6."""
    identified = EventBasedController(predictive.gait, design="identified", jacobians=predictive.jacobians,
                                      beta_scale=predictive.beta_scale, options=env.unwrapped.config.step_options(),
                                      observation_scale=predictive.observation_scale).bind(env.unwrapped.config)
    assert _episode(env, identified, 15, 6)[0] <= 2
    walked, failure, state, actions = _episode(env, predictive, 15, 6)
    assert (walked, failure) == (6, None)
    obs, _ = env.reset(seed=15)
    np.testing.assert_array_equal(predictive.predict(obs)[0], actions[0])  # its observation decides it
    assert state.shape == (predictive_state_size(),) and predictive.state_size == state.size
    law = predictive.predictive
    assert state[law.layout.count] == 3 and state[law.layout.steps] == 6  # identified at the first 3 impacts


@pytest.mark.slow
@pytest.mark.ci_subset
def test_in_full_order_the_predictive_reference_identifies_from_the_first_impact_alone(predictive):
    """Full order, a 5 % lighter torso, episode 0: identified from every impact, the tracking
    error after the first puts the torso 10 % lighter and slips in step 4 (measured); from the
    first impact alone, the law walks it (measured: 50 steps), here 5."""
    gait = predictive.gait
    env = gym.make("AsymBiped-v0", observe_impact=True, mode="full", plant_params={"m3": 0.95 * gait.params.m3})
    full = predictive.bind(env.unwrapped.config)
    assert full.predictive.identified_impacts == 1 and predictive.predictive.identified_impacts == 3
    walked, failure, state, _ = _episode(env, full, 0, 5)
    assert (walked, failure) == (5, None)
    layout = full.predictive.layout
    assert state[layout.count] == 1 and state[layout.steps] == 5
    with pytest.raises(ValueError, match=r"identified_impacts must be in 1\.\.3"):
        type(predictive.predictive)(gait, predictive.identifying.sensitivity, None, 0.3, identified_impacts=0)


def test_the_predictive_reference_walks_the_gaits_robot_as_the_lqr_does(predictive):
    """On the gait's robot it takes the own-orbit law at every step: its betas are the LQR's to
    2 % of the largest, and it walks."""
    env = gym.make("AsymBiped-v0", observe_impact=True)
    policy = predictive.bind(env.unwrapped.config)
    lqr = EventBasedController(predictive.gait, jacobians=predictive.jacobians, beta_scale=predictive.beta_scale,
                               observation_scale=predictive.observation_scale)
    walked, failure, _, actions = _episode(env, policy, 0, 4)
    assert (walked, failure) == (4, None)
    obs, _ = env.reset(seed=0)
    reference, _ = lqr.predict(obs)
    np.testing.assert_allclose(actions[0], reference, atol=0.02 * np.abs(reference).max())


def test_the_predictive_reference_keeps_a_memory_per_robot(predictive):
    env = gym.make("AsymBiped-v0", observe_impact=True)
    predictive = predictive.bind(env.unwrapped.config)
    obs, _ = env.reset(seed=5)
    batch = np.stack([obs, obs])
    actions, state = predictive.predict(batch)
    np.testing.assert_array_equal(actions[0], actions[1])  # the same observation, the same decision
    again, _ = predictive.predict(batch)
    np.testing.assert_array_equal(again, actions)
    _, state2 = predictive.predict(batch, state)
    assert np.all(state2[:, predictive.predictive.layout.count] == 2)  # the same impact twice: two impacts seen
    fresh, state3 = predictive.predict(batch, state2, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(fresh[0], actions[0])
    assert state3[0, predictive.predictive.layout.count] == 1 and state3[1, predictive.predictive.layout.count] == 3


@pytest.mark.parametrize("horizon", [1, 3, 4])
def test_the_memory_layout_covers_one_robots_memory_once(horizon):
    layout = MemoryLayout.of(horizon)
    cells = np.zeros(layout.size, int)
    for part in (layout.impacts, layout.dp, layout.plan):
        cells[part] += 1
    for index in (layout.count, layout.has_plan, layout.steps):
        cells[index] += 1
    assert np.all(cells == 1)
    rows = [layout.impact_row(k) for k in range(3)]
    assert rows[0].start == layout.impacts.start and rows[-1].stop == layout.impacts.stop
    assert layout.plan.stop - layout.plan.start == horizon * 6 and predictive_state_size(horizon) == layout.size


def test_the_predictive_reference_refuses_bad_input(env, predictive):
    with pytest.raises(ValueError, match="design='predictive' reads the joint rates"):
        EventBasedController.from_env(gym.make("AsymBiped-v0"), design="predictive")
    with pytest.raises(ValueError, match="use predict"):
        predictive.beta(Stance.LEFT, predictive.gait.z_star(Stance.RIGHT))
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"state must have shape \(1, {predictive.state_size}\)"):
        predictive.predict(obs, np.zeros(18))
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        type(predictive.predictive)(predictive.gait, predictive.identifying.sensitivity, None, 0.3, horizon=0)


def test_a_robot_whose_own_orbit_cannot_be_differentiated_is_planned_toward_its_linearised_one(
        setting, predictive, monkeypatch):
    import controllers.predictive as module

    gait = setting[0]

    def undifferentiable(*args, **kwargs):
        raise RuntimeError("the own orbit's A_1, F_1: 1 of 18 perturbed steps failed (slip)")

    monkeypatch.setattr(module, "own_orbit_law", undifferentiable)
    robot = PlanningModel.of(gait, gait.params, predictive.identifying.sensitivity)
    assert robot.law is None and not robot.own_orbit
    np.testing.assert_allclose(robot.target[Stance.RIGHT], gait.z_star(Stance.RIGHT), atol=1e-9)
    assert np.all(robot.law_plan(Stance.LEFT, gait.z_star(Stance.RIGHT), 3, 0.3) == 0.0)


def test_the_planning_models_are_cached_least_recently_used_first_and_per_robot_of_a_batch(predictive,
                                                                                          monkeypatch):
    """A batch of n robots keeps at least 4 n models, so that walking a batch does not solve a
    robot's own orbit again at every step; the least recently used model goes first."""
    from controllers.predictive import PredictiveLaw

    made = []
    monkeypatch.setattr(PlanningModel, "of", classmethod(lambda cls, gait, params, sens: made.append(params) or
                                                         object()))
    law = PredictiveLaw(predictive.gait, predictive.identifying.sensitivity, None, 0.3, cache_size=2)
    a, b, c = (np.full(11, x) * 1e-3 for x in (1.0, 2.0, 3.0))
    first = law.planning_model(a)
    law.planning_model(b)
    assert law.planning_model(a) is first and len(made) == 2  # a was used last: b goes next
    law.planning_model(c)
    assert law.planning_model(a) is first and len(made) == 3
    law.planning_model(b)
    assert len(made) == 4
    monkeypatch.setattr(law, "_beta", lambda stance, z, rates, valid, memory: (np.zeros(6), memory))
    law.betas(np.full(3, int(Stance.LEFT)), np.zeros((3, 3)), np.zeros((3, 8)), np.ones((3, 8), bool),
              np.zeros((3, law.state_size)))
    assert law._cache_size == 12
