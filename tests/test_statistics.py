"""Wilson intervals and the rliable aggregates of an evaluation."""

import numpy as np
import pytest
from scipy import stats

from training.statistics import aggregate, episode_scores, wilson_interval


@pytest.mark.parametrize("wins, n", [(0, 10), (3, 10), (10, 10), (97, 100), (1, 1), (25, 50)])
def test_wilson_matches_statsmodels(wins, n):
    proportion = pytest.importorskip("statsmodels.stats.proportion")
    expected = proportion.proportion_confint(wins, n, alpha=0.05, method="wilson")
    assert wilson_interval(wins, n) == pytest.approx(expected, abs=1e-12)


def test_wilson_known_value_and_symmetry():
    # 0 of 10: the upper end is z^2 / (n + z^2) = 0.2775
    assert wilson_interval(0, 10)[1] == pytest.approx(1.959963984540054**2 / (10 + 1.959963984540054**2))
    assert wilson_interval(0, 50)[0] == 0.0 and wilson_interval(50, 50)[1] == 1.0
    low, high = wilson_interval(3, 20)
    assert wilson_interval(17, 20) == pytest.approx((1 - high, 1 - low))


@pytest.mark.parametrize("wins, n", [(-1, 10), (11, 10), (0, 0)])
def test_wilson_refuses_impossible_counts(wins, n):
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(wins, n)


def _results(steps_by_method: dict, max_steps: int = 50) -> dict:
    """A minimal evaluation result: one condition per column of each method's steps."""
    n_conditions = len(next(iter(steps_by_method.values())))
    conditions = []
    for k in range(n_conditions):
        conditions.append({"name": f"c{k}", "results": {m: {"steps": list(cols[k])}
                                                        for m, cols in steps_by_method.items()}})
    return {"max_steps": max_steps, "conditions": conditions}


def test_episode_scores_pool_the_members_as_runs():
    res = _results({"a": [[50, 25], [0, 10]], "b": [[5, 5], [50, 50]]})
    x = episode_scores(res, ["a", "b"])
    assert x.shape == (4, 2)
    np.testing.assert_allclose(x[:, 0], [1.0, 0.5, 0.1, 0.1])
    np.testing.assert_allclose(x[:, 1], [0.0, 0.2, 1.0, 1.0])
    with pytest.raises(ValueError, match="no results"):
        episode_scores(res, ["a", "c"])


def test_aggregate_iqm_is_the_trimmed_mean_and_the_interval_brackets_it():
    pytest.importorskip("rliable")
    rng = np.random.default_rng(0)
    good = rng.integers(30, 51, size=(3, 40))  # 3 conditions x 40 episodes
    bad = rng.integers(0, 20, size=(3, 40))
    res = _results({"good": good, "bad": bad})
    agg = aggregate(res, reps=500)
    for name, steps in (("good", good), ("bad", bad)):
        scores = steps.T / 50.0
        low, point, high = agg[name]["iqm"]
        assert point == pytest.approx(stats.trim_mean(scores.ravel(), 0.25))
        assert low <= point <= high
        assert agg[name]["mean"][1] == pytest.approx(scores.mean())
        assert (agg[name]["runs"], agg[name]["conditions"]) == (40, 3)
    assert agg["good"]["iqm"][0] > agg["bad"]["iqm"][2]  # separated methods: disjoint intervals


def test_aggregate_groups_pool_seeds():
    pytest.importorskip("rliable")
    res = _results({"ppo": [[50] * 10, [0] * 10], "ppo_2": [[0] * 10, [50] * 10]})
    agg = aggregate(res, {"ppo": ["ppo", "ppo_2"]}, reps=200)
    assert agg["ppo"]["runs"] == 20 and agg["ppo"]["mean"][1] == pytest.approx(0.5)
