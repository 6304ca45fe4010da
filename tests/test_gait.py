"""The shipped gaits (every name of GAITS): periodicity, validity re-checked by code
independent of the optimiser, the file format and its parameter check, and a short design run
(slow)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from asym_biped_env.constraints.virtual import theta_of
from asym_biped_env.gait.design import DesignLimits, GaitDesignProblem, design_gait, project_to_ground
from asym_biped_env.gait.io import DEFAULT_GAIT, GAITS, GaitMismatchError, load_gait
from asym_biped_env.gait.pipeline import FAST, PUBLISHED_GUESS, PUBLISHED_X1_MINUS, TIGHT
from asym_biped_env.hybrid.step import StepOptions, simulate_step
from asym_biped_env.model.biped import Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import fixed_point_residual

STANCES = (Stance.LEFT, Stance.RIGHT)


@pytest.fixture(scope="module", params=sorted(GAITS))
def gait(request):
    return load_gait(request.param, outputs="actuated")


@pytest.fixture(scope="module")
def nominal_steps(gait):
    """Each nominal step, recorded with the env's integrator and mu = 0.6."""
    model = gait.model
    out = {}
    for stance in STANCES:
        prev = stance.other
        imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
        r = simulate_step(model, gait.phase(stance), imp.q_plus, imp.dq_plus,
                          options=replace(FAST, record=True))
        out[stance] = (imp, r)
    return out


def test_shipped_gait_file_exists_and_loads():
    assert DEFAULT_GAIT.is_file(), f"the shipped gait is missing: {DEFAULT_GAIT}"
    data = json.loads(DEFAULT_GAIT.read_text())
    for key in ("params", "phases", "x_minus", "z_star", "heuristic_outputs", "design"):
        assert key in data
    assert data["phases"]["left"]["degree"] == 5 and data["phases"]["right"]["degree"] == 3
    gait = load_gait()
    for stance in STANCES:
        q, dq = gait.q_minus[stance], gait.dq_minus[stance]
        z = np.array([q[1], -dq[0] - 0.5 * dq[2], dq[1]])  # the chart of S ∩ Z
        np.testing.assert_allclose(gait.z_star(stance), z, atol=1e-12)
        assert abs(gait.model.swing_foot_position(q, stance)[2]) < 1e-9  # on the guard


def test_periodic_under_the_fast_integrator(gait):
    res = fixed_point_residual(gait, FAST)
    assert np.linalg.norm(res["return"]) < 1e-6


@pytest.mark.slow
@pytest.mark.ci_subset
def test_periodic_under_the_tight_integrator(gait):
    res = fixed_point_residual(gait, TIGHT)
    assert np.linalg.norm(res["return"]) < 1e-9


def test_nominal_steps_succeed_and_end_at_the_orbit(gait, nominal_steps):
    """Each step from the other phase's impact ends at this phase's x^- (the full state, not
    only z: the guard can have two roots in theta for one q2)."""
    for stance, (_, r) in nominal_steps.items():
        assert r.failure is None, f"{stance.name} support: {r.failure}"
        np.testing.assert_allclose(r.q_minus, gait.q_minus[stance], atol=1e-6)
        np.testing.assert_allclose(r.dq_minus, gait.dq_minus[stance], atol=1e-5)


@pytest.mark.parametrize("stance", STANCES, ids=["left", "right"])
def test_validity_rechecked_independently(gait, nominal_steps, stance):
    """Each design constraint recomputed from the recorded trajectory with model-level code:
    the ground force from the COM acceleration by finite differences (F = M (a_com + g)),
    clearance and gap from forward kinematics, torques from the recorded inputs."""
    limits = DesignLimits()
    model = gait.model
    imp, r = nominal_steps[stance]
    tr = r.trajectory
    t, q, dq, u = (np.asarray(tr[k]) for k in ("t", "q", "dq", "u"))
    # theta strictly increasing
    theta = theta_of(q)
    assert np.all(np.diff(theta) > 0)
    assert np.min(-dq[:, 0] - 0.5 * dq[:, 2]) >= limits.min_dtheta - 1e-6
    # ground reaction force from the COM: M a_com by central differences of v_com
    v_com = np.einsum("nij,nj->ni", model.com_jacobian(q, stance), dq)
    interior = slice(2, len(t) - 2)  # skip the end samples (one-sided differences, guard step)
    a_com = np.gradient(v_com, t, axis=0)[interior]
    force = model.params.total_mass * (a_com + np.array([0.0, 0.0, model.params.g]))
    exact = model.ground_reaction_force(q[interior], dq[interior], np.asarray(tr["ddq"])[interior], stance)
    np.testing.assert_allclose(force, exact, atol=0.5)  # the oracle agrees with the model to 0.5 N
    assert force[:, 2].min() >= limits.min_normal_force - 0.5
    ratio = np.hypot(force[:, 0], force[:, 1]) / force[:, 2]
    assert ratio.max() <= 0.6  # the friction coefficient
    # swing foot: clear of the ground between lift-off and strike, 1.5 cm at mid-step, no crossing
    foot = model.swing_foot_position(q, stance)
    s = (theta - theta[0]) / (theta_of(r.q_minus) - theta[0])
    inside = (s > 0.1) & (s < 0.9)
    assert foot[inside, 2].min() > 0.0
    mid = np.argmin(np.abs(s - 0.5))
    assert foot[mid, 2] >= 0.015
    lateral = np.abs(foot[:, 1])  # the stance foot is at the origin
    assert lateral.min() >= limits.min_lateral_gap - 1e-3
    # torques
    assert np.abs(u).max() <= limits.max_torque + 1e-6
    # impact that starts the step: positive impulse inside the friction cone, trailing foot lifts off
    fx, fy, fz, _ = imp.impulse
    assert fz > 0 and np.hypot(fx, fy) <= 0.6 * fz
    assert imp.trailing_foot_velocity[2] > 0


def test_design_record_matches_recheck(gait, nominal_steps):
    design = gait.design
    for stance, (_, r) in nominal_steps.items():
        key = stance.name.lower()
        assert design["step_time_s"][key] == pytest.approx(r.step_time, abs=2e-3)
        # The record's peak comes from the tight RK4 (every 0.5 ms); the step's own figure from
        # its accepted points (up to 15 ms apart), which can miss a peak right after the impact
        # (default gait, right support: 9.51 against 9.78 N m). The 1 ms trajectory sees it:
        # measured 9.7773 against 9.7792, and 15.04999 against 15.04999 at an impact.
        dense_peak = float(np.abs(r.trajectory["u"]).max())
        assert design["peak_torque_Nm"][key] == pytest.approx(dense_peak, rel=1e-3)
        assert r.peak_torque <= dense_peak + 1e-9
    # every design margin is met, except that paper-x1 did not reach the friction target of its
    # last rounds (0.45): its ratio must still stay below mu = 0.6
    limits = DesignLimits(**design["limits"])
    for name, margin in design["margins"].items():
        if name.endswith("friction_ratio") and "rounds" in design:  # the paper-x1 record
            assert limits.max_friction_ratio - margin <= 0.6, (name, margin)
        else:
            assert margin >= -1e-6, (name, margin)


def test_load_refuses_other_parameters():
    other = replace(BipedParams(), m3=6.0)
    with pytest.raises(GaitMismatchError, match="gait design --params"):
        load_gait(params=other)
    assert load_gait(params=BipedParams()).params == BipedParams()


def test_load_rejects_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no gait file"):
        load_gait(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ValueError, match="format"):
        load_gait(bad)


def test_heuristic_outputs_are_the_default_and_selectable():
    heuristic = load_gait()
    data = json.loads(DEFAULT_GAIT.read_text())
    assert list(heuristic.selection[0]) == data["heuristic_outputs"]["left"]
    assert load_gait(outputs="actuated").selection[0] == ("q3", "q4", "q5", "q6", "q7", "q8")


@pytest.mark.slow
def test_short_design_run_from_the_published_guess_improves_the_residual():
    params = BipedParams()
    model = GaitDesignProblem(params, np.zeros(16)).model
    q1 = project_to_ground(model, PUBLISHED_X1_MINUS[0], Stance.LEFT)
    problem = GaitDesignProblem(params, np.concatenate([q1, PUBLISHED_X1_MINUS[1]]),
                                options=StepOptions(friction_coefficient=1e9, min_normal_force=-1e9,
                                                    fall_height=1e-3, scuff_tolerance=0.05))
    x0 = problem.pack(np.r_[PUBLISHED_GUESS["x2_minus_q"], PUBLISHED_GUESS["x2_minus_dq"]],
                      (np.array([PUBLISHED_GUESS["alpha_1_2"], PUBLISHED_GUESS["alpha_1_3"]]),))
    before = np.linalg.norm(problem.evaluate(x0[None])["residual"][0])
    result = design_gait(problem, x0, max_iterations=8, stages=("periodic",))
    assert result.residual_norm < 0.5 * before


def test_right_support_of_degree_above_three_uses_its_middle_rows():
    """A right-support Bezier of degree 4 takes its middle row from the decision vector (it was
    left NaN), in the simulation the optimiser sees as in the decoded gait."""
    params = BipedParams()
    gait = load_gait(outputs="actuated")
    x1 = np.r_[gait.q_minus[Stance.LEFT], gait.dq_minus[Stance.LEFT]]
    problem = GaitDesignProblem(params, x1, degrees=(5, 4))
    middle_left = np.asarray(gait.phase(Stance.LEFT).alpha)[2:4]
    row = np.linspace(-0.3, 0.3, 6)
    V = problem.pack(np.r_[gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT]], (middle_left, row[None]))
    alpha = problem.simulate(V[None])["phases"][Stance.RIGHT].alpha
    assert np.all(np.isfinite(alpha))
    np.testing.assert_array_equal(alpha[0, 2], row)


def test_the_design_watches_one_selection_or_one_per_phase():
    """The watched selection's sigma is a design constraint: a pair of selections is watched
    phase by phase, and a wrong one is refused (it once read as sigma = 0)."""
    from asym_biped_env.constraints.outputs import PAPER_C1, PAPER_C2, WALKING_COM

    gait = load_gait(outputs="actuated")
    x1 = np.r_[gait.q_minus[Stance.LEFT], gait.dq_minus[Stance.LEFT]]
    assert GaitDesignProblem(BipedParams(), x1).watched == {Stance.LEFT: WALKING_COM, Stance.RIGHT: WALKING_COM}
    pair = GaitDesignProblem(BipedParams(), x1, heuristic=(PAPER_C1, PAPER_C2))
    assert pair.watched == {Stance.LEFT: PAPER_C1, Stance.RIGHT: PAPER_C2}
    V = pair.pack(np.r_[gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT]],
                  (np.asarray(gait.phase(Stance.LEFT).alpha)[2:4],))
    right = pair.simulate(V[None])["steps"][Stance.RIGHT]
    assert 0.05 < right.monitor_decoupling_sigma[0] < 0.2  # C2 in right support: 0.082 on the dense output
    with pytest.raises(ValueError, match="6 controlled variables"):
        GaitDesignProblem(BipedParams(), x1, heuristic=("q3", "q4"))


def test_a_candidate_whose_dense_decoupling_collapses_is_no_gait():
    """The paper-outputs pipeline's last check, on the default orbit: its own heuristic passes,
    the paper's C1/C2 is refused with the place where it collapses."""
    import json

    from asym_biped_env.constraints.outputs import PAPER_C1, PAPER_C2
    from asym_biped_env.gait.io import gait_path
    from asym_biped_env.gait.pipeline import NoGaitFound, _check_dense_decoupling

    data = json.loads(gait_path("default").read_text())
    _check_dense_decoupling(data, 0.05)
    assert data["design"]["decoupling_dense"]["left"]["min_sigma"] > 2.0
    data["heuristic_outputs"] = {"left": list(PAPER_C1), "right": list(PAPER_C2)}
    with pytest.raises(NoGaitFound, match="of left support on the dense output") as exc:
        _check_dense_decoupling(data, 0.05)
    assert exc.value.data["design"]["decoupling_dense"]["left"]["det_sign_changes_at_s"]
