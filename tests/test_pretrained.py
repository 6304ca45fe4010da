"""The shipped agents (``training/agents``): each loads by name and walks.

``asym-biped evaluate --agent pretrained:NAME`` loads them right after ``pip install``. Each
directory holds the model, its run's ``config.yml`` (the exact settings it was trained with)
and ``selection.json`` (why this seed was shipped).
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")
yaml = pytest.importorskip("yaml")

from training.evaluation import Condition, load_agent, pretrained_dir, pretrained_names, run_condition

# Mean |beta| (rad) of each shipped agent over the episode below (seed 0 at 0.1x the paper's
# perturbation, 50 steps), as measured. The episode is deterministic; 1 % leaves room for round-off
# in the integrator carried over 50 steps, while another model, another action -> beta map or a
# policy pinned at the action box's bound (0.3 rad) lies far outside it.
MEAN_ABS_BETA = {"ppo": 0.1761, "residual-ppo": 0.00650, "sac": 0.0800, "sac-mismatch-h2-impact-distilled": 0.1322}


def test_the_methods_of_the_benchmark_ship():
    assert {"ppo", "sac"} <= set(pretrained_names())


@pytest.mark.parametrize("name", pretrained_names())
def test_shipped_agent_loads_and_walks_one_episode(name, env_kwargs):
    if env_kwargs:
        pytest.skip("the shipped agents walk the shipped gait")
    agent = load_agent(f"pretrained:{name}")
    assert agent.method == name
    config = yaml.safe_load((pretrained_dir(name) / "config.yml").read_text())
    assert config["algo"] == agent.algo and config["residual_scale"] == agent.residual_scale
    selection = json.loads((pretrained_dir(name) / "selection.json").read_text())
    assert config["seed"] == selection["best_seed"]
    # One episode from 0.1x the paper's perturbation, where every shipped agent walks.
    res = run_condition(Condition("basin", "heuristic", 0.1), {name: agent}, 1, 0)[name]
    assert res["steps"] == [50], res["failures"]
    assert name in MEAN_ABS_BETA, f"measure {name}'s mean |beta| on this episode and add it to MEAN_ABS_BETA"
    assert res["mean_abs_beta"] == pytest.approx(MEAN_ABS_BETA[name], rel=0.01)


def test_unknown_pretrained_name_lists_the_shipped_ones():
    with pytest.raises(ValueError, match=r"no pretrained agent 'td3'; the shipped ones are \['ppo'"):
        load_agent("pretrained:td3")
