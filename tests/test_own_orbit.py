"""A robot's own orbit under the gait's constraints, and the LQR around it (asym_biped_env.own_orbit)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import asym_biped_env.own_orbit as own_orbit_module
from asym_biped_env import load_gait
from asym_biped_env.event_design import lqr_weights, periodic_lqr
from asym_biped_env.model import Stance
from asym_biped_env.own_orbit import RESIDUAL_TOLERANCE, OwnOrbit, _residual, own_orbit, own_orbit_law
from asym_biped_env.poincare import phase_jacobians, return_map


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def test_the_gaits_robot_has_the_gaits_orbit_and_its_lqr(gait):
    """On the gait's robot the orbit found is the gait's (z* itself, beta* = 0, no step), and the
    law around it is the reference's periodic LQR (its gains from differences of 1e-4 here)."""
    orbit = own_orbit(gait, gait.params, stages=1)
    assert orbit.converged and orbit.reason == "" and orbit.iterations == 0
    np.testing.assert_allclose(orbit.z2, gait.z_star(Stance.RIGHT), atol=1e-9)
    np.testing.assert_allclose(orbit.z1, gait.z_star(Stance.LEFT), atol=2e-6)
    assert np.max(np.abs(orbit.beta1)) == np.max(np.abs(orbit.beta2)) == 0.0
    law = own_orbit_law(gait, orbit)
    j = [phase_jacobians(gait, s) for s in (Stance.LEFT, Stance.RIGHT)]
    K1, K2 = periodic_lqr((j[0].A, j[1].A), (j[0].F, j[1].F), *lqr_weights(0.01))
    for K, stance in ((K1, Stance.LEFT), (K2, Stance.RIGHT)):
        np.testing.assert_allclose(law.gain[stance], K, rtol=0.02, atol=0.02 * np.abs(K).max())
    assert law.rho_closed < 1.0 < law.rho_open  # the gait is open-loop unstable
    z_off = gait.z_star(Stance.RIGHT) + np.array([0.01, 0.0, 0.0])
    np.testing.assert_allclose(law.beta(Stance.LEFT, z_off, 0.3), np.clip(-K1 @ [0.01, 0, 0], -0.3, 0.3),
                               rtol=0.03, atol=1e-4)


def test_a_heavier_torso_has_a_fixed_point_of_its_own_return_map(gait):
    """A 5 % heavier torso: the point found is a fixed point of that robot's return map (Eq. 20),
    checked by the return map itself, with small constant betas."""
    heavier = replace(gait.params, m3=1.05 * gait.params.m3)
    robot = replace(gait, params=heavier)
    orbit = own_orbit(gait, heavier, stages=2)
    assert orbit.converged
    x = np.concatenate([orbit.z2, orbit.beta1, orbit.beta2])
    assert np.max(np.abs(_residual(robot, x))) < RESIDUAL_TOLERANCE  # boxes
    np.testing.assert_allclose(return_map(robot, orbit.z2[None], orbit.beta1[None], orbit.beta2[None])[0],
                               orbit.z2, atol=1e-6)
    assert 0 < max(np.max(np.abs(orbit.beta1)), np.max(np.abs(orbit.beta2))) < 0.01  # rad
    assert np.abs(orbit.z2 - gait.z_star(Stance.RIGHT)).max() > 1e-4  # another orbit than the gait's
    assert own_orbit_law(robot, orbit).rho_closed < 1.0


def test_the_continuation_carries_its_jacobian_from_stage_to_stage(gait, monkeypatch):
    """L1 0.5 % longer over the default 10 stages: the Jacobian of one stage serves the next
    (fewer Jacobians than stages), and the point found is still a fixed point of that robot's
    return map."""
    taken = []
    jacobian = own_orbit_module._residual_jacobian
    monkeypatch.setattr(own_orbit_module, "_residual_jacobian", lambda *a, **k: taken.append(1) or jacobian(*a, **k))
    longer = replace(gait.params, L1=1.005 * gait.params.L1)
    orbit = own_orbit(gait, longer)
    assert orbit.converged and 1 <= len(taken) < 10
    x = np.concatenate([orbit.z2, orbit.beta1, orbit.beta2])
    assert np.max(np.abs(_residual(replace(gait, params=longer), x))) < RESIDUAL_TOLERANCE


def test_no_orbit_is_a_result_with_a_reason_and_bad_input_is_refused(gait):
    """A robot far from the gait's (legs 30 % longer) has no orbit near it: a result with the
    stage that failed, never an exception; the law refuses it, and stages < 1 is refused."""
    far = replace(gait.params, L1=1.3 * gait.params.L1, L2=1.3 * gait.params.L2)
    orbit = own_orbit(gait, far, stages=1)
    assert not orbit.converged and "(stage 1 of 1)" in orbit.reason and np.all(np.isnan(orbit.z2))
    assert OwnOrbit.failed("x", 0).to_dict()["converged"] is False
    with pytest.raises(ValueError, match="needs a converged orbit"):
        own_orbit_law(gait, orbit)
    with pytest.raises(ValueError, match="stages must be >= 1"):
        own_orbit(gait, gait.params, stages=0)


def test_a_law_on_an_orbit_whose_steps_fail_is_refused_by_name(gait):
    """An "orbit" whose perturbed steps fall back (a theta rate of 0.05 rad/s at the section):
    the law raises RuntimeError naming the phase and the failure, never NaN gains."""
    z = np.array([0.045, 0.05, 0.6])
    orbit = OwnOrbit(True, "", 0, z, z, np.zeros(6), np.zeros(6))
    with pytest.raises(RuntimeError, match=r"the own orbit's A_1, F_1: \d+ of 18 perturbed steps failed"):
        own_orbit_law(gait, orbit)
