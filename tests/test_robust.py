"""Closed-loop robustness margins of a gait (gait/robust.py) and the named gaits of the loader."""

import numpy as np
import pytest

from asym_biped_env.gait import robust
from asym_biped_env.gait.io import GAITS, gait_path, load_gait
from asym_biped_env.hybrid.step import simulate_steps
from asym_biped_env.model.biped import Stance
from asym_biped_env.published import PAPER_PERTURBATION


@pytest.fixture(scope="module")
def gait():
    return load_gait(outputs="actuated")


@pytest.fixture(scope="module")
def gains(gait):
    return robust.closed_loop_gains(gait, 0.01)


def test_box_corners_are_the_scaled_paper_box():
    c = robust.box_corners(3.0)
    assert c.shape == (8, 3)
    np.testing.assert_array_equal(np.abs(c), np.tile(3.0 * PAPER_PERTURBATION, (8, 1)))
    assert len({tuple(np.sign(r)) for r in c}) == 8


def test_corner_margins_at_scale_zero_are_the_nominal_steps(gait, gains):
    """From the box's centre every walk is the nominal orbit: the margins are the nominal steps'
    figures, computed here from the two steps directly."""
    limits = robust.RobustLimits(scale=0.0, steps=2)
    margins = robust.corner_margins(gait, gains, limits)
    assert margins.shape == (8, len(robust.MARGINS))
    model = gait.model
    worst = {}
    for stance in (Stance.LEFT, Stance.RIGHT):
        prev = stance.other
        imp = model.impact(gait.q_minus[prev], gait.dq_minus[prev], prev)
        r = simulate_steps(model, gait.phase(stance), imp.q_plus[None], imp.dq_plus[None], None, "hzd",
                           robust.RELAXED)
        worst[stance] = r
    fn = min(float(worst[s].min_normal_force[0]) for s in worst)
    ratio = max(float(worst[s].max_friction_ratio[0]) for s in worst)
    np.testing.assert_allclose(margins[:, 0], (fn - limits.min_normal_force) / 10.0, rtol=1e-6)
    np.testing.assert_allclose(margins[:, 1], (limits.max_friction_ratio - ratio) / 0.1, rtol=1e-6)
    assert np.all(margins > robust.FAILED)


def test_corner_margins_grade_and_fail(gait, gains):
    """Small boxes are measured (finite, above FAILED); a box far outside the basin has walks
    that fail, scored FAILED, never NaN."""
    small = robust.corner_margins(gait, gains, robust.RobustLimits(scale=0.01))
    assert np.all(np.isfinite(small)) and np.all(small > robust.FAILED)
    huge = robust.corner_margins(gait, gains, robust.RobustLimits(scale=20.0))
    assert np.all(np.isfinite(huge))
    assert np.any(np.all(huge == robust.FAILED, axis=1))


def test_named_gaits_resolve_and_unknown_names_list_them(tmp_path):
    assert gait_path(None) == gait_path("default")
    assert gait_path("default").is_file()
    for name in GAITS:
        assert gait_path(name).is_file(), name
    with pytest.raises(ValueError, match=r"unknown gait 'nope'.*default"):
        gait_path("nope")
    path = tmp_path / "mine.json"
    assert gait_path(path) == path and gait_path(str(path)) == path


@pytest.fixture(scope="module")
def free_x1_problem_and_vector(gait):
    """The design problem with x1^- free and the decision vector of a shipped gait."""
    from asym_biped_env.gait.design import GaitDesignProblem
    from asym_biped_env.gait.io import gait_to_dict
    from asym_biped_env.gait.pipeline import DEFAULT_LIMITS, _start_vector

    x1 = np.r_[gait.q_minus[Stance.LEFT], gait.dq_minus[Stance.LEFT]]
    problem = GaitDesignProblem(gait.params, x1, free_x1=True, limits=DEFAULT_LIMITS)
    rolls = {s: gait.phase(s).roll for s in (Stance.LEFT, Stance.RIGHT)}
    data = gait_to_dict(gait, rolls, gait.selection)
    return problem, _start_vector(problem, data)


def test_checkpoint_resumes_the_exact_vector(free_x1_problem_and_vector):
    import json

    from asym_biped_env.gait.pipeline import _checkpoint, _start_vector

    problem, V = free_x1_problem_and_vector
    data = json.loads(json.dumps(_checkpoint(problem, V, problem.params, [{"stage": "robust", "scale": 0.3}], 1.0)))
    np.testing.assert_array_equal(_start_vector(problem, data), V)
    assert data["design"]["stages"][0]["scale"] == 0.3


def test_reachable_scale_backs_off_from_a_box_with_failing_walks(gait, gains, free_x1_problem_and_vector):
    """20x the box has walks that fail outright: the stage goes to a smaller box, halfway steps
    from the one reached, where no walk fails (or to the smallest step)."""
    from asym_biped_env.gait.pipeline import MIN_SCALE_STEP, _reachable_scale

    problem, V = free_x1_problem_and_vector
    scale = _reachable_scale(problem, V, 0.0, 20.0)
    assert 0.0 < scale < 20.0
    margins = robust.corner_margins(gait, gains, robust.RobustLimits(scale=scale))
    assert np.all(margins > robust.FAILED) or scale <= MIN_SCALE_STEP
    assert _reachable_scale(problem, V, 0.0, 0.01) == 0.01  # nothing fails there: the target itself


def test_closed_loop_success_is_seeded_and_graded(gait, gains):
    """From the fixed point every walk succeeds; far outside the basin none does; the same
    seed gives the same figure."""
    assert robust.closed_loop_success(gait, gains, scale=0.0, walks=4, steps=4) == 1.0
    assert robust.closed_loop_success(gait, gains, scale=20.0, walks=8, steps=4) < 0.5
    a = robust.closed_loop_success(gait, gains, scale=1.0, walks=8, steps=4, seed=3)
    assert a == robust.closed_loop_success(gait, gains, scale=1.0, walks=8, steps=4, seed=3)
    assert 0.0 <= a <= 1.0


def test_error_robots_change_one_leg_segment_each():
    gait = load_gait(outputs="actuated")
    robots, errors = robust.error_robots(gait, 0.01)
    assert len(robots) == errors.shape[0] == 2 * len(robust.MODEL_ERROR_FIELDS)
    base = gait.params
    for robot, dp in zip(robots, errors):
        changed = {f for f in base.to_dict() if getattr(robot.params, f) != getattr(base, f)}
        (field,) = changed
        i = robust.MODEL_ERROR_FIELDS.index(field)
        assert dp[i] in (0.01, -0.01) and np.count_nonzero(dp) == 1
        np.testing.assert_allclose(getattr(robot.params, field), (1.0 + dp[i]) * getattr(base, field), rtol=1e-15)


def test_model_error_walks_are_each_robots_own_walks(gait, gains):
    """The batch of changed robots (one call, impacts grouped by robot) gives each robot's walk
    run alone on a gait whose robot is that robot, with the same targets; with no error every
    walk is the nominal orbit's."""
    import dataclasses

    sens = robust.model_error_sensitivity(gait)
    limits = robust.RobustLimits(model_error=0.005, model_error_scale=0.5)
    margins = robust.model_error_margins(gait, gains, sens, limits)
    robots, errors = robust.error_robots(gait, 0.005)
    assert margins.shape == (len(robots) * 8, len(robust.MARGINS))
    for k in (0, 5):
        alone = dataclasses.replace(gait, params=robots[k].params)
        shift = sens.orbit_shift(np.repeat(errors[k:k + 1], 8, axis=0))
        walks = robust.walk_batch(alone, gains, robust.box_corners(0.5), limits.steps, robust.RELAXED, shifts=shift)
        np.testing.assert_allclose(margins[8 * k:8 * (k + 1)], robust._worst_margins(walks, limits), rtol=1e-9,
                                   atol=1e-9)
    nominal = robust.model_error_margins(gait, gains, sens, robust.RobustLimits(model_error=0.0, steps=2))
    at_centre = robust.corner_margins(gait, gains, robust.RobustLimits(scale=0.0, steps=2))
    np.testing.assert_allclose(nominal, np.repeat(at_centre[:1], len(nominal), axis=0), rtol=1e-9, atol=1e-12)


def test_model_error_walks_aim_at_each_robots_own_orbit(gait, gains):
    """A robot with L4 + 0.05 % started on its own orbit (the linearised shift) and regulated to it
    stays near it; regulated to the gait's orbit instead, the LQR pulls it away (beta != 0)."""
    sens = robust.model_error_sensitivity(gait)
    robots, errors = robust.error_robots(gait, 0.0005)
    k = 2 * robust.MODEL_ERROR_FIELDS.index("L4")
    shift = sens.orbit_shift(errors[k:k + 1])
    own = robust.walk_batch(gait, gains, shift[Stance.RIGHT], 2, robust.RELAXED, [robots[k]], shift)
    end = own[-1][0].z[0] - (gait.z_star(Stance.RIGHT) + shift[Stance.RIGHT][0])
    away = robust.walk_batch(gait, gains, shift[Stance.RIGHT], 2, robust.RELAXED, [robots[k]])
    end_away = away[-1][0].z[0] - (gait.z_star(Stance.RIGHT) + shift[Stance.RIGHT][0])
    assert np.all(np.abs(end) < 0.1 * PAPER_PERTURBATION)  # the linearisation's error only
    assert np.max(np.abs(end_away) / PAPER_PERTURBATION) > 5 * np.max(np.abs(end) / PAPER_PERTURBATION)


def test_eq42_gains_leave_a_over_m_and_unknown_designs_are_refused(gait):
    """design="paper": Eq. 42's gains, so each phase's closed-loop map is A_v / m (F_v has full
    row rank), independent of the LQR's."""
    from asym_biped_env.poincare import phase_jacobians

    K1, K2 = robust.closed_loop_gains(gait, 0.01, design="paper", m=4.0)
    for stance, K in ((Stance.LEFT, K1), (Stance.RIGHT, K2)):
        j = phase_jacobians(gait, stance, options=robust.RELAXED)
        np.testing.assert_allclose(j.A - j.F @ K, j.A / 4.0, atol=1e-9 * np.abs(j.A).max())
    with pytest.raises(ValueError, match="design must be one of"):
        robust.closed_loop_gains(gait, 0.01, design="nope")


def test_keep_best_never_ends_below_its_start(gait, free_x1_problem_and_vector):
    """With keep_best the result is the start or a counted iterate with a larger smallest walk
    margin: one SLSQP iteration on the 0.5x box, its corner margins measured again here."""
    from asym_biped_env.gait.design import gait_from_vector

    problem, V0 = free_x1_problem_and_vector
    limits = robust.RobustLimits(scale=0.5)
    V, log = robust.maximise_robust_margin(problem, V0, limits, iterations=1, trust=0.03, keep_best=True)

    def smallest(V):
        g = gait_from_vector(problem, V)
        return robust.corner_margins(g, robust.closed_loop_gains(g, limits.beta_weight), limits).min()

    assert log[0]["smallest_margin"] == pytest.approx(smallest(V0))
    assert smallest(V) >= smallest(V0) - 1e-9
    counted = [line["smallest_margin"] for line in log if line["residual"] <= robust.BEST_RESIDUAL
               and line["smallest_nominal_margin"] >= robust.BEST_NOMINAL]
    assert smallest(V) == pytest.approx(max(counted))


def test_the_authority_constraint_is_each_phases_sigma_min_of_F(gait, free_x1_problem_and_vector):
    """min_authority: (sigma_min(F_v) - min_authority) / AUTHORITY_UNIT per phase, F_v from the
    phase Jacobians of the candidate (the shipped gait with the actuated outputs: 0.0037 and
    0.0023, below 0.006)."""
    from asym_biped_env.poincare import phase_jacobians

    problem, V0 = free_x1_problem_and_vector
    sigma = robust.beta_authority(gait)
    for s, value in zip((Stance.LEFT, Stance.RIGHT), sigma):
        F = phase_jacobians(gait, s, options=robust.RELAXED).F
        assert value == pytest.approx(np.linalg.svd(F, compute_uv=False)[-1])
    limits = robust.RobustLimits(min_authority=0.006)
    f = robust._Epigraph(problem, limits, np.maximum(np.abs(V0), 0.1))
    authority = f.authority(f.walked_gait(V0))
    np.testing.assert_allclose(authority, (sigma - 0.006) / robust.AUTHORITY_UNIT, rtol=1e-6, atol=1e-9)
    assert np.all(authority < 0)


def test_leg_sensitivity_margins_join_the_walk_margins(gait, gains, free_x1_problem_and_vector):
    """max_leg_sensitivity: bound - |d P_1 / d(p/p0)| x 1 % in boxes per section coordinate and leg
    segment, after the corner walks' margins; with the actuated outputs the shipped gait's q2
    moves 6.2-7.7 boxes per 1 % (11.4 with torso roll)."""
    problem, V0 = free_x1_problem_and_vector
    legs = robust.leg_sensitivity(gait)
    assert legs.shape == (3, len(robust.MODEL_ERROR_FIELDS))
    assert 6.0 <= np.abs(legs[0]).min() and np.abs(legs[0]).max() <= 8.0
    limits = robust.RobustLimits(max_leg_sensitivity=5.0)
    np.testing.assert_allclose(robust.leg_sensitivity_margins(gait, limits), (5.0 - np.abs(legs)).ravel())
    f = robust._Epigraph(problem, limits, np.maximum(np.abs(V0), 0.1))
    walked = f.walked_gait(V0)
    margins = f.walk_margins(walked, (gains, None))
    corners = robust.corner_margins(walked, gains, limits).ravel()
    np.testing.assert_allclose(margins[:corners.size], corners)
    np.testing.assert_allclose(margins[corners.size:], robust.leg_sensitivity_margins(walked, limits))
    assert f.walk_margins(None, (gains, None)).size == margins.size


def test_the_studies_walk_with_the_default_gaits_heuristic_outputs():
    """pipeline.STUDY_SELECTION is the shipped default gait's own heuristic selection."""
    from asym_biped_env.gait import pipeline

    assert load_gait("default").selection == pipeline.STUDY_SELECTION


def test_study_stages_checkpoint_each_stage_and_resume(tmp_path):
    """pipeline.run_study_stages: one stage of one SLSQP iteration writes its checkpoint and log
    entry; run again with the same stages it resumes there and runs none."""
    from asym_biped_env.gait import pipeline

    stages = [({"stage": "test-study", "bound": 1}, robust.RobustLimits(scale=0.3), 1)]
    _, vector, log, _ = pipeline.run_study_stages(tmp_path, stages)
    assert [entry["stage"] for entry in log] == ["test-study"] and log[0]["bound"] == 1
    assert (tmp_path / "checkpoint.json").exists() and (tmp_path / "stage_1.json").exists()
    _, resumed, log2, _ = pipeline.run_study_stages(tmp_path, stages)
    assert log2 == log
    np.testing.assert_allclose(resumed, vector, rtol=0, atol=1e-12)
