"""Full order on the controller's model: the inner loop (Eq. 16) computes its torques from the
model it was given, the plant integrates its own dynamics (Eq. 3).

Oracles: the plant's own work-energy balance along a recorded step (the torques' work on the
actuated joints is the change of its kinetic plus potential energy), the plant's impact map
called on its own, the zero dynamics (hzd) of the same plant, and the single env against the
vector env.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from asym_biped_env import load_gait
from asym_biped_env.envs.config import EnvArgumentError
from asym_biped_env.hybrid.step import StepOptions, simulate_step
from asym_biped_env.model import BipedModel, Stance

ENV_ID = "AsymBiped-v0"


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def lighter_torso(gait, factor=0.95):
    return BipedModel(replace(gait.params, m3=factor * gait.params.m3))


def post_impact(gait, stance=Stance.LEFT):
    """The nominal post-impact state of phase ``stance``."""
    prev = stance.other
    imp = gait.model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
    return imp.q_plus, imp.dq_plus


def full_step(gait, plant, controller, **options):
    q, dq = post_impact(gait)
    return simulate_step(plant, gait.phase(Stance.LEFT), q, dq, mode="full", controller=controller,
                         options=StepOptions(**options))


def test_the_plants_own_model_in_the_inner_loop_is_todays_step_exactly(gait):
    """controller=None, the plant itself and a copy of it all run Eq. 16 on the plant's model."""
    plant = lighter_torso(gait)
    own = full_step(gait, plant, None)
    for controller in (plant, BipedModel(plant.params)):
        r = full_step(gait, plant, controller)
        np.testing.assert_array_equal(r.q_minus, own.q_minus)
        np.testing.assert_array_equal(r.dq_minus, own.dq_minus)
        assert r.step_time == own.step_time and r.peak_torque == own.peak_torque
    # with its own model the inner loop tracks exactly (h_c zeroes the outputs at the impact):
    # measured 3.4e-10 (|y|) and 2.0e-8 (|dy|), the integration error
    assert own.failure is None and own.peak_output_error < 1e-8 and own.peak_output_rate_error < 1e-7


def test_a_controller_model_other_than_the_plant_leaves_a_tracking_error_linear_in_the_mismatch(gait):
    """The inner loop on the gait's model: the outputs leave zero, by an amount proportional to
    a small mismatch (the closed loop of Eq. 17 is linear in its disturbance)."""
    errors = {}
    for factor in (0.99, 0.95):
        r = full_step(gait, lighter_torso(gait, factor), gait.model)
        assert r.failure is None
        errors[factor] = (r.peak_output_error, r.peak_output_rate_error)
    # measured at the default eps = 0.02 s: |y| 0.0023 / 0.0113 rad, |dy| 0.028 / 0.139 rad/s (1 % / 5 %
    # lighter torso)
    assert 0.001 < errors[0.99][0] < 0.005 and 0.01 < errors[0.99][1] < 0.06
    np.testing.assert_allclose(np.array(errors[0.95]) / np.array(errors[0.99]), 5.0, rtol=0.05)
    exact = full_step(gait, lighter_torso(gait), None)
    assert np.max(np.abs(full_step(gait, lighter_torso(gait), gait.model).z - exact.z)) > 1e-4


def test_the_plant_integrates_its_own_dynamics_work_equals_energy_change(gait):
    """Along a recorded full-order step of a mismatched plant, the work of the applied torques
    on the actuated joints equals the plant's change of kinetic + potential energy (its own
    Eq. 3: with another robot's dynamics the balance would not close)."""
    plant = lighter_torso(gait, 0.9)
    r = full_step(gait, plant, gait.model, record=True, record_dt=2e-4)
    assert r.failure is None
    tr = r.trajectory
    kinetic, potential = plant.energy(tr["q"], tr["dq"], Stance.LEFT)
    energy = kinetic + potential
    power = np.einsum("tj,tj->t", tr["u"], tr["dq"][:, 2:])
    t = tr["t"]
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
    change = energy - energy[0]
    scale = np.max(np.abs(work))
    assert scale > 1.0  # J: the torques do work
    # measured 4.1e-5 of the largest work (the trapezoid over 0.2 ms samples)
    assert np.max(np.abs(change - work)) < 1e-3 * scale
    # the same balance with the gait's model in place of the plant's fails
    k_other, p_other = gait.model.energy(tr["q"], tr["dq"], Stance.LEFT)
    other = k_other + p_other
    assert np.max(np.abs(other - other[0] - work)) > 1e-2 * scale


def test_the_step_ends_in_the_plants_own_impact(gait):
    plant = lighter_torso(gait)
    r = full_step(gait, plant, gait.model)
    imp = plant.impact(r.q_minus, r.dq_minus, Stance.LEFT)
    np.testing.assert_array_equal(r.impact.q_plus, imp.q_plus)
    np.testing.assert_array_equal(r.impact.dq_plus, imp.dq_plus)
    np.testing.assert_array_equal(r.impact.impulse, imp.impulse)


def walk(mode, steps=3, **kwargs):
    env = gym.make(ENV_ID, mode=mode, reset_noise=0.0, **kwargs)
    env.reset(seed=0)
    infos = [env.step(np.zeros(6, dtype=np.float32))[4] for _ in range(steps)]
    return env, infos


def test_under_a_lighter_torso_full_order_differs_from_the_zero_dynamics_and_reports_its_error(gait):
    plant = {"m3": 0.95 * gait.params.m3}
    _, hzd = walk("hzd", plant_params=plant)
    _, full = walk("full", plant_params=plant)
    _, own = walk("full", plant_params=plant, controller_params=plant)
    # beta = 0 on the mismatched robot: the first two steps walk, the third reaches its section
    # state and then fails at its impact (in all three)
    for walk_ in (hzd, full, own):
        assert [i["failure"] for i in walk_[:2]] == [None, None] and "z" in walk_[2]
    # measured after 3 steps: 5.5e-2 against hzd (the inner loop on the gait's model), 3.9e-7
    # with the plant's own model in the inner loop (the zero dynamics, up to integration error)
    assert np.max(np.abs(full[-1]["z"] - hzd[-1]["z"])) > 1e-5
    assert np.max(np.abs(own[-1]["z"] - hzd[-1]["z"])) < 2e-6
    assert all(i["peak_output_error"] > 1e-3 and i["peak_output_rate_error"] > 1e-2 for i in full)
    assert all(i["peak_output_error"] < 1e-6 for i in own)
    assert "peak_output_error" not in hzd[0]


def test_with_no_mismatch_full_order_is_unchanged(gait):
    _, default = walk("full")
    _, named = walk("full", controller_params={})
    for a, b in zip(default, named, strict=True):
        np.testing.assert_array_equal(a["z"], b["z"])
        assert a["peak_output_error"] == b["peak_output_error"]


def test_the_vector_env_equals_the_single_env_under_a_controller_mismatch(gait):
    plant = {"m3": 0.95 * gait.params.m3}
    kwargs = dict(mode="full", plant_params=plant, reset_noise=0.0)
    vec = gym.make_vec(ENV_ID, num_envs=2, **kwargs)
    vec.reset(seed=0)
    _, single = walk("full", steps=2, plant_params=plant)
    for k in range(2):
        _, _, _, _, info = vec.step(np.zeros((2, 6), dtype=np.float32))
        # to rounding: numpy's vectorised set-up of a batch of 2 differs from a batch of 1 in the
        # last bits (2.4e-14 in hzd with no mismatch); measured here 2.2e-13 after two steps
        np.testing.assert_allclose(info["z"][0], single[k]["z"], rtol=0, atol=1e-11)
        np.testing.assert_allclose(info["peak_output_error"][0], single[k]["peak_output_error"], rtol=1e-6)


@pytest.mark.parametrize("name, value", [("epsilon", -0.1), ("kp", 0.0), ("kd", float("nan"))])
def test_bad_gains_are_refused_by_name(name, value):
    with pytest.raises(EnvArgumentError, match=name):
        gym.make(ENV_ID, mode="full", **{name: value})


@pytest.mark.parametrize("name", ["epsilon", "kp", "kd", "controller_params", "torque_limit"])
def test_the_inner_loops_arguments_need_full_order(name):
    value = {"epsilon": 0.05, "kp": 1.0, "kd": 2.0, "controller_params": {"m3": 4.4}, "torque_limit": 50.0}[name]
    with pytest.raises(ValueError, match=f"{name} needs mode='full'"):
        gym.make(ENV_ID, mode="hzd", **{name: value})


def test_bad_controller_params_are_refused():
    with pytest.raises(EnvArgumentError, match="controller_params"):
        gym.make(ENV_ID, mode="full", controller_params=[1.0])
    with pytest.raises(ValueError, match="controller_params"):
        gym.make(ENV_ID, mode="full", controller_params={"nope": 1.0})


def test_the_gains_reach_the_inner_loop():
    """A slower inner loop (a larger epsilon) tracks the same step less tightly."""
    plant = {"m3": 4.0}
    _, tight = walk("full", steps=1, plant_params=plant, epsilon=0.05)
    _, loose = walk("full", steps=1, plant_params=plant, epsilon=0.1)
    assert loose[0]["peak_output_error"] > tight[0]["peak_output_error"]
