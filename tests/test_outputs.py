"""Tests of the controlled variables and output selections (paper Sect. 3.1, Eq. 8-12).

Oracles:

* the numbers of ``docs/conventions.md`` ("Heuristic controlled variables") at the paper's
  published pre-impact configurations (cond(M13) about 114 for C1 and 41 for C2 with the
  lateral COM, about 4.8e3 for C2 with the walking-axis COM; N = [0, 0, 25, 25, 0, 0] for C1);
* the COM rows against central finite differences of ``model.com_position``;
* ``[M11 M12 M13]`` against the variables' definitions written out here and evaluated on
  ``q1 = -theta - q3 / 2`` (Eq. 11), differenced in (theta, q2, q_a).
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from asym_biped_env.constraints.outputs import (
    ACTUATED,
    PAPER_C1,
    PAPER_C2,
    VARIABLES,
    WALKING_COM,
    M13ConditionError,
    controlled_variable_rows,
    output_matrices,
    resolve_selection,
)
from asym_biped_env.model import BipedModel, Stance

LEFT, RIGHT = Stance.LEFT, Stance.RIGHT
PUBLISHED_PATH = pathlib.Path(__file__).resolve().parent / "data" / "published_values.json"

# Fallback copy of the published pre-impact configurations (Sect. 4), used only to check
# that the data file says the same.
X1_MINUS_Q = np.array([-0.333, -0.027, 0.360, -0.293, 0.064, 0.038, -0.506, 0.212])
X2_MINUS_Q = np.array([-0.365, 0.041, 0.229, -0.391, -0.055, -0.009, -0.881, 0.167])


@pytest.fixture(scope="module")
def model():
    return BipedModel()


@pytest.fixture(scope="module")
def published():
    """(q1^-, left support) and (q2^-, right support) from tests/data/published_values.json."""
    if not PUBLISHED_PATH.is_file():
        pytest.skip(f"published values not found at {PUBLISHED_PATH}")
    data = json.loads(PUBLISHED_PATH.read_text())
    q1, q2 = np.array(data["x1_minus"]["q"]), np.array(data["x2_minus"]["q"])
    np.testing.assert_array_equal(q1, X1_MINUS_Q)
    np.testing.assert_array_equal(q2, X2_MINUS_Q)
    assert tuple(data["controlled_variables"]["C1"]) == PAPER_C1
    assert tuple(data["controlled_variables"]["C2"]) == PAPER_C2
    return {LEFT: q1, RIGHT: q2}


def with_walking_com(names):
    return tuple("x_cm_walk" if n == "x_cm" else n for n in names)


# ------------------------------------------------------------ published numbers
def test_paper_c1_condition_and_roll_gain(model, published):
    out = output_matrices(model, PAPER_C1, LEFT, published[LEFT])
    assert 100.0 <= out.condition_M13 <= 130.0, out.condition_M13
    np.testing.assert_allclose(out.N, [0.0, 0.0, 25.07, 25.07, 0.0, 0.0], rtol=0, atol=0.05)
    assert out.uses_roll
    assert out.names == PAPER_C1


def test_paper_c2_condition(model, published):
    out = output_matrices(model, PAPER_C2, RIGHT, published[RIGHT])
    assert 35.0 <= out.condition_M13 <= 47.0, out.condition_M13
    assert out.uses_roll


def test_paper_c2_with_walking_axis_com_is_near_singular(model, published):
    out = output_matrices(model, with_walking_com(PAPER_C2), RIGHT, published[RIGHT])
    assert 4e3 <= out.condition_M13 <= 6e3, out.condition_M13


@pytest.mark.parametrize("stance", [LEFT, RIGHT], ids=["left", "right"])
def test_actuated_selection_is_identity(model, published, stance):
    out = output_matrices(model, ACTUATED, stance, published[stance])
    np.testing.assert_array_equal(out.M13, np.eye(6))
    np.testing.assert_array_equal(out.M12, np.zeros(6))
    np.testing.assert_array_equal(out.N, np.zeros(6))
    # The actuated joints do not depend on theta or q2 in the coordinates of Eq. (11).
    np.testing.assert_array_equal(out.M11, np.zeros(6))
    assert out.condition_M13 == pytest.approx(1.0)
    assert not out.uses_roll


# ------------------------------------------------------------ independent oracles
def _com_gradient(model, q, stance, axis, h):
    grad = np.zeros(8)
    for j in range(8):
        e = np.zeros(8)
        e[j] = h
        grad[j] = (model.com_position(q + e, stance)[axis] - model.com_position(q - e, stance)[axis]) / (2 * h)
    return grad


@pytest.mark.parametrize("stance", [LEFT, RIGHT], ids=["left", "right"])
@pytest.mark.parametrize("name, axis", [("x_cm", 1), ("x_cm_walk", 0)], ids=["lateral", "walking"])
def test_com_rows_equal_finite_difference_gradient(model, published, stance, name, axis):
    q = published[stance]
    row = controlled_variable_rows(model, [name], stance, q)[0]
    errors = []
    for h in (1e-4, 5e-5):
        errors.append(np.max(np.abs(row - _com_gradient(model, q, stance, axis, h))))
    assert errors[-1] < 1e-8, errors
    # and the row is not the gradient of the other horizontal axis
    other = _com_gradient(model, q, stance, 1 - axis, 1e-5)
    assert np.max(np.abs(row - other)) > 1e-2


def _variable(name, q, model, stance, q_ref):
    """The controlled variables from their definitions (Sect. 3.1), COM linearised at q_ref."""
    q1, q2, q3, q4, q5, q6, _q7, _q8 = q
    if name in ACTUATED:
        return q[int(name[1:]) - 1]
    if name == "q_Tor_L":
        return q1 + q3 + q4
    if name == "q_Tor_F":
        return q2 + q5
    if name == "q_Hip_F":
        return q5 - q6
    axis = 1 if name == "x_cm" else 0
    grad = _com_gradient(model, q_ref, stance, axis, 1e-5)
    return model.com_position(q_ref, stance)[axis] + grad @ (q - q_ref)


def _q_of(theta, q2, qa):
    """Eq. (11) written out: q1 = -theta - q3 / 2."""
    return np.concatenate([[-theta - 0.5 * qa[0], q2], qa])


@pytest.mark.parametrize("selection, stance", [(PAPER_C1, LEFT), (PAPER_C2, RIGHT), (WALKING_COM, LEFT),
                                               (with_walking_com(PAPER_C1), LEFT)],
                         ids=["C1", "C2", "walking_com", "C1-walk"])
def test_output_matrices_match_definitions(model, published, selection, stance):
    q_ref = published[stance]
    out = output_matrices(model, selection, stance, q_ref)
    theta0 = -q_ref[0] - 0.5 * q_ref[2]
    r0 = np.concatenate([[theta0, q_ref[1]], q_ref[2:]])

    def C(r):
        q = _q_of(r[0], r[1], r[2:])
        return np.array([_variable(n, q, model, stance, q_ref) for n in selection])

    M = np.zeros((6, 8))
    for j in range(8):
        e = np.zeros(8)
        e[j] = 1e-3  # C is linear in r: the difference is exact up to rounding
        M[:, j] = (C(r0 + e) - C(r0 - e)) / 2e-3
    np.testing.assert_allclose(out.M11, M[:, 0], rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.M12, M[:, 1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.M13, M[:, 2:], rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.N, np.linalg.lstsq(M[:, 2:], M[:, 1], rcond=None)[0], rtol=1e-8, atol=1e-8)
    assert out.condition_M13 == pytest.approx(np.linalg.cond(M[:, 2:]), rel=1e-6)


# ------------------------------------------------------------------- bad input
@pytest.mark.parametrize("selection", [("q4", "q5", "q6", "q7", "q8", "q_Hip_F"),
                                       ("q_Tor_L", "q_Tor_F", "q_Hip_F", "q5", "q6", "q7")],
                         ids=["hip_roll_combination", "torso_combination"])
def test_singular_selection_raises(model, published, selection):
    # Independent check that the selection really is singular: q_Hip_F = q5 - q6 repeats
    # information already selected, so M13 has a zero singular value.
    q_ref = published[LEFT]
    T = np.array([[_variable(n, e, model, LEFT, q_ref) - _variable(n, np.zeros(8), model, LEFT, q_ref)
                   for e in np.eye(8)] for n in selection])
    psi = np.zeros((8, 8))
    psi[0, 0], psi[0, 2], psi[1, 1] = -1.0, -0.5, 1.0
    psi[2:, 2:] = np.eye(6)
    assert np.linalg.svd((T @ psi)[:, 2:], compute_uv=False)[-1] < 1e-12
    with pytest.raises(M13ConditionError, match="condition number"):
        output_matrices(model, selection, LEFT, q_ref)
    assert issubclass(M13ConditionError, ValueError)


def test_unknown_variable_raises_listing_allowed_names(model, published):
    with pytest.raises(ValueError, match="q_bogus") as info:
        output_matrices(model, ("q_bogus", "q4", "q5", "q6", "q7", "q8"), LEFT, published[LEFT])
    for name in VARIABLES:
        assert name in str(info.value)


@pytest.mark.parametrize("names", [ACTUATED[:5], (*ACTUATED, "q_Tor_L"), ()], ids=["five", "seven", "none"])
def test_wrong_count_raises(model, published, names):
    with pytest.raises(ValueError, match="6"):
        output_matrices(model, names, LEFT, published[LEFT])


def test_q1_and_q2_are_not_controlled_variables(model, published):
    # q1, q2 are unactuated; selecting them is not allowed.
    with pytest.raises(ValueError, match="unknown controlled variable"):
        output_matrices(model, ("q1", "q4", "q5", "q6", "q7", "q8"), LEFT, published[LEFT])


def test_resolve_selection():
    assert resolve_selection("paper") == (PAPER_C1, PAPER_C2)
    assert resolve_selection("actuated") == (ACTUATED, ACTUATED)
    assert resolve_selection("walking_com") == (WALKING_COM, WALKING_COM)
    assert resolve_selection([list(PAPER_C1), list(ACTUATED)]) == (PAPER_C1, ACTUATED)
    with pytest.raises(ValueError, match="paper"):
        resolve_selection("bogus")
    with pytest.raises(ValueError, match="outputs must be a selection name"):
        resolve_selection(42)


# ------------------------------------------------- decoupling along the orbit (dense output)
@pytest.fixture(scope="module")
def default_gait():
    from asym_biped_env.gait.io import load_gait
    return load_gait("default")


def test_decoupling_profile_matches_the_kernels_witness(default_gait):
    """numpy's SVD of the matrix assembled here against the step kernel's own Jacobi witness,
    sample by sample, for the gait's heuristic selection (the same orbit)."""
    from dataclasses import replace

    from asym_biped_env.gait.selection import decoupling_profile
    from asym_biped_env.hybrid.step import StepOptions, simulate_steps

    gait, stance = default_gait, Stance.LEFT
    profile = decoupling_profile(gait, gait.selection, stance, record_dt=1e-2)
    imp = gait.model.impact(gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT], Stance.RIGHT)
    opts = replace(StepOptions(friction_coefficient=1e9, min_normal_force=-1e9), record=True, record_dt=1e-2)
    witness = simulate_steps(gait.model, gait.phase(stance), imp.q_plus[None], imp.dq_plus[None],
                             options=opts).trajectory
    np.testing.assert_allclose(witness["s"], profile["s"], atol=1e-7)  # two orbits: integrator error apart
    np.testing.assert_allclose(witness["decoupling_sigma"], profile["sigma"], rtol=1e-6)
    assert np.all(np.sign(profile["det"]) == np.sign(profile["det"][0]))  # healthy: no sign change


def test_the_papers_c1_decoupling_changes_sign_in_left_support(default_gait):
    """The evidence against a gait for C1/C2: the determinant of C1's decoupling matrix has
    opposite signs at the two ends of left support, so sigma_min vanishes in between."""
    from asym_biped_env.gait.selection import decoupling_collapse

    c = decoupling_collapse(default_gait, "paper", record_dt=1e-3)
    left = c["left"]
    assert left["det_at_start"] * left["det_at_end"] < 0
    assert len(left["det_sign_changes_at_s"]) == 1 and 0.3 < left["det_sign_changes_at_s"][0] < 0.6
    assert left["min_sigma"] < 0.02 and abs(left["at_s"] - left["det_sign_changes_at_s"][0]) < 0.01
    assert c["right"]["det_sign_changes_at_s"] == [] and c["right"]["min_sigma"] > 0.05
