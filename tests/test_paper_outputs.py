"""The paper's C1/C2 outputs (Sect. 4) measured by this project against an independent study.

``tests/data/c1_regular_orbits.json`` holds two period-2 orbits of an independent search on which
C1's and C2's decoupling determinants keep one sign along the whole step, with that study's
smallest singular values (the project's measure: the decoupling matrix without row
normalisation). On the shipped default gait C1's determinant changes sign at s = 0.442 (the
study: 0.442044).
"""

import json
import pathlib
from dataclasses import replace

import numpy as np
import pytest

from asym_biped_env.gait.design import GaitDesignProblem, gait_from_vector
from asym_biped_env.gait.io import load_gait
from asym_biped_env.gait.orbit import orbit_roll_profiles
from asym_biped_env.gait.pipeline import DEFAULT_LIMITS, _start_vector
from asym_biped_env.gait.robust import RELAXED
from asym_biped_env.gait.selection import decoupling_collapse
from asym_biped_env.params import BipedParams

ORBITS = json.loads((pathlib.Path(__file__).parent / "data" / "c1_regular_orbits.json").read_text())["orbits"]


def _orbit_gait(orbit: dict):
    """The orbit as a gait of this project (its own q2*(theta)), and its periodicity residual."""
    x1 = np.r_[orbit["x1_minus"]["q"], orbit["x1_minus"]["dq"]]
    problem = GaitDesignProblem(BipedParams(), x1, free_x1=True, limits=DEFAULT_LIMITS)
    alpha = np.zeros((6, 6))
    alpha[2], alpha[3] = orbit["alpha_1_2"], orbit["alpha_1_3"]
    V = _start_vector(problem, {"x_minus": {"left": orbit["x1_minus"], "right": orbit["x2_minus"]},
                                "phases": {"left": {"alpha": alpha.tolist()}}})
    residual = problem.evaluate(V[None])["residual"][0]
    gait = gait_from_vector(problem, V)
    rolls = orbit_roll_profiles(gait, RELAXED)  # its left step scuffs under the env's limits
    return replace(gait, phases={s: replace(p, roll=rolls[s]) for s, p in gait.phases.items()}), residual


@pytest.mark.parametrize("orbit", ORBITS, ids=[o["name"] for o in ORBITS])
def test_the_handed_over_orbits_are_periodic_here_and_c1_c2_stay_regular_along_them(orbit):
    gait, residual = _orbit_gait(orbit)
    assert np.linalg.norm(residual) < 1e-7  # measured 1.2e-9 / 1.5e-9 (the study, on its model: 6e-11)
    collapse = decoupling_collapse(gait, "paper")  # the 0.5 ms dense output
    study = orbit["study"]
    for phase in ("left", "right"):
        assert collapse[phase]["det_sign_changes_at_s"] == [], phase
        np.testing.assert_allclose(collapse[phase]["min_sigma"], study["sigma_min_project_measure"][phase],
                                   rtol=0.01, err_msg=phase)
        assert abs(collapse[phase]["at_s"] - study["sigma_min_at_s"][phase]) < 0.002, phase
    assert collapse["left"]["det_at_start"] < 0 and collapse["left"]["det_at_end"] < 0


def test_on_the_default_gait_c1_changes_sign_mid_step():
    collapse = decoupling_collapse(load_gait("default"), "paper")["left"]
    (s,) = collapse["det_sign_changes_at_s"]
    assert abs(s - 0.442) < 0.002 and abs(collapse["at_s"] - 0.442) < 0.002
    assert collapse["det_at_start"] > 0 > collapse["det_at_end"] and collapse["min_sigma"] < 0.005
