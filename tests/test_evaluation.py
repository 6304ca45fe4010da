"""training.evaluation and ``asym-biped evaluate``: same seeds, metrics, suites, outputs.

Gait: the shipped default gait; without it the tests that simulate are skipped.
``ASYM_BIPED_TEST_GAIT=PATH`` (with ``ASYM_BIPED_TEST_MU``, default 2.0) points them at another
gait file for development, as in tests/test_env.py. Walking steps cost ~0.1 s per robot, so the
fast tests take 1-2 steps of 2 robots; the full suite on a tiny budget is ``slow``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from asym_biped_env import load_gait
from training import robots
from training.evaluation import (
    BASIN_SCALES,
    CONVERGENCE_THRESHOLD,
    LOW_FRICTION,
    MISMATCHES,
    Condition,
    condition_env_kwargs,
    evaluate_main,
    format_table,
    method_groups,
    parse_env_kwargs,
    suite_conditions,
)
from training.statistics import wilson_interval


# ------------------------------------------------------------ no simulation
def test_suites_cover_the_scales_mismatches_and_the_full_order():
    assert suite_conditions() == [Condition("paper")]
    quick = suite_conditions("quick")
    assert [c.scale for c in quick] == list(map(float, BASIN_SCALES)) == [0.1, 0.3, 1, 2, 3, 5, 10, 20]
    full = suite_conditions("full")
    for outputs in ("heuristic", "actuated"):
        mine = [c for c in full if c.outputs == outputs]
        assert sorted(c.scale for c in mine if c.group in ("paper", "basin")) == [0.1, 0.3, 1, 2, 3, 5, 10, 20]
        assert {c.mismatch for c in mine if c.group == "mismatch"} == set(robots.SUITE_MISMATCHES)
        assert [c.mode for c in mine if c.group == "full_order"] == ["full"]
        assert [c.friction for c in mine if c.group == "friction"] == [LOW_FRICTION]
    assert len({c.name for c in full}) == len(full)
    model_error = suite_conditions("model_error")
    assert {c.name for c in model_error} <= {c.name for c in full}
    for mode in ("hzd", "full"):  # each robot and each param_noise level, in both modes, at 1x
        mine = [c for c in model_error if c.mode == mode]
        assert {c.mismatch for c in mine if c.mismatch} == set(robots.MODEL_ERRORS)
        assert [c.param_noise for c in mine if c.param_noise is not None] == [0.01, 0.02, 0.05]
        assert all(c.scale == 1.0 and c.outputs == "heuristic" for c in mine)
    assert Condition("model_error", param_noise=0.02, mode="full").name == "heuristic/x1/param_noise0.02/full"
    assert Condition("friction", "actuated", 1.0, friction=0.4).name == "actuated/x1/mu0.4"
    with pytest.raises(ValueError, match="suite must be one of"):
        suite_conditions("huge")


def test_the_model_error_table_pools_the_leg_segments_per_mode():
    from training.report import format_model_error_table

    def cond(name, mode, mismatch=None, noise=None, wins=0):
        steps = [50] * wins + [3] * (10 - wins)
        result = {"steps": steps, "success_rate": wins / 10}
        return {"name": name, "group": "model_error", "mode": mode, "mismatch": mismatch, "param_noise": noise,
                "results": {"reference": result}}

    conditions = [cond("a", "hzd", noise=0.01, wins=7), cond("b", "hzd", "torso_mass-5%", wins=5),
                  cond("c", "hzd", "L1+1%", wins=2), cond("d", "hzd", "L4-1%", wins=4),
                  cond("e", "full", "L2-1%", wins=0), cond("g", "hzd", "L5+0.5%", wins=9), cond("f", "paper")]
    conditions[-1]["group"] = "paper"
    lines = format_model_error_table({"conditions": conditions}, {"reference": ["reference"]})
    rows = [line for line in lines if line.startswith("| ") and "---" not in line][1:]
    assert rows[0].startswith("| param_noise 0.01 | hzd | 70 % [")
    assert rows[1].startswith("| torso_mass-5% | hzd | 50 % [")
    assert rows[2].startswith("| each leg segment ±1 % (2 robots pooled) | hzd | 30 % [")  # 6 of 20
    assert rows[3].startswith("| each leg segment ±0.5 % (1 robots pooled) | hzd | 90 % [")
    assert rows[4].startswith("| each leg segment ±1 % (1 robots pooled) | full | 0 % [0, ")
    assert len(rows) == 5


def test_a_model_error_condition_sets_the_plant_the_noise_and_the_mode():
    kw = condition_env_kwargs(Condition("model_error", param_noise=0.02, mode="full"))
    assert kw["param_noise"] == 0.02 and kw["mode"] == "full" and "plant_params" not in kw
    kw = condition_env_kwargs(Condition("model_error", mismatch="L4-1%", mode="full"))
    assert kw["mode"] == "full" and kw["plant_params"].L4 == pytest.approx(0.99 * load_gait().params.L4)
    assert "param_noise" not in kw


def test_mismatch_parameters_are_the_stated_ones():
    from asym_biped_env.params import BipedParams

    p = BipedParams()
    assert MISMATCHES["torso_mass+20%"](p).m3 == pytest.approx(1.2 * p.m3)
    assert MISMATCHES["torso_mass-20%"](p).m3 == pytest.approx(0.8 * p.m3)
    for k in ("L1", "L2", "L4", "L5"):
        assert getattr(MISMATCHES["leg_lengths+5%"](p), k) == pytest.approx(1.05 * getattr(p, k))
        assert getattr(MISMATCHES["leg_lengths-5%"](p), k) == pytest.approx(0.95 * getattr(p, k))
    s = MISMATCHES["swapped_asymmetry"](p)
    assert (s.L1, s.m1, s.L5, s.m5) == (p.L5, p.m5, p.L1, p.m1)
    from dataclasses import asdict

    small = {"torso_mass+5%": ("m3", 1.05), "torso_mass-5%": ("m3", 0.95)}
    small.update({f"{k}{sign}{size}%": (k, 1.0 + float(size) / 100 * (1 if sign == "+" else -1))
                  for k in ("L1", "L2", "L4", "L5") for sign in "+-" for size in ("1", "0.5")})
    assert set(small) == set(robots.SMALL_ERRORS)
    for name, (field, factor) in small.items():  # that one field, nothing else
        changed = {k: v for k, v in asdict(MISMATCHES[name](p)).items() if v != asdict(p)[k]}
        assert changed == {field: pytest.approx(factor * getattr(p, field))}, name


def test_parse_env_kwargs():
    assert parse_env_kwargs(["outputs=actuated", "beta_scale=0.2", "reset_noise=(0.01, 0.05, 0.05)",
                             "torque_limit=None", "gait=/tmp/x.json"]) == {
        "outputs": "actuated", "beta_scale": 0.2, "reset_noise": (0.01, 0.05, 0.05), "torque_limit": None,
        "gait": "/tmp/x.json"}
    with pytest.raises(ValueError, match="key=value"):
        parse_env_kwargs(["nokey"])


def test_evaluation_and_cli_import_no_sb3_or_matplotlib():
    # (yaml is not in the list: numba imports it, when installed, to read its own config file)
    code = ("import sys, training.evaluation, training, training.cli, training.train; "
            "bad = [m for m in ('stable_baselines3', 'torch', 'matplotlib') if m in sys.modules]; "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_evaluate_parser_has_the_suite_options():
    import argparse

    from training.cli import add_evaluate_parser

    parser = argparse.ArgumentParser()
    add_evaluate_parser(parser.add_subparsers(dest="command"))
    a = parser.parse_args(["evaluate"])
    assert (a.agent, a.suite, a.out, a.episodes, a.seed) == ([], None, "results", None, 0)
    a = parser.parse_args(["evaluate", "--agent", "a.zip", "b.zip", "--agent", "c", "--suite", "full", "--out", "d",
                           "--episodes", "7", "--seed", "3"])
    assert (a.agent, a.suite, a.out, a.episodes, a.seed) == (["a.zip", "b.zip", "c"], "full", "d", 7, 3)
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--suite", "huge"])


# --------------------------------------------------------------- simulation
@pytest.fixture(scope="module")
def quick_run(env_kwargs, tmp_path_factory):
    """``asym-biped evaluate --suite quick`` on a tiny budget (2 episodes, 2 steps, scales x1 and x5)."""
    out = tmp_path_factory.mktemp("eval")
    results = evaluate_main(suite="quick", out=str(out), episodes=2, seed=11, env_kwargs=env_kwargs, max_steps=2,
                            conditions=suite_conditions("quick", scales=(1, 5)), verbose=False)
    return out, results


def test_quick_suite_writes_json_table_and_plot(quick_run):
    out, results = quick_run
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["suite"] == "quick" and on_disk["episodes"] == 2 and on_disk["max_steps"] == 2
    assert [c["name"] for c in on_disk["conditions"]] == ["heuristic/x1", "heuristic/x5"]
    table = (out / "results.md").read_text()
    assert table == format_table(results)
    assert table.count("| heuristic/x5 |") == 2
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert (out / "success_vs_scale.png").stat().st_size > 0
    assert (out / "phase_portrait_heuristic.png").stat().st_size > 0


def test_every_method_runs_on_the_same_seeds(quick_run):
    _, results = quick_run
    assert set(results["methods"]) == {"reference", "beta0"}
    assert results["seeds"] == [11, 12]
    for c in results["conditions"]:
        assert set(c["results"]) == {"reference", "beta0"}
        ref = c["results"]["reference"]
        for r in c["results"].values():
            assert r["seeds"] == [11, 12]
            np.testing.assert_array_equal(r["initial_deviation"], ref["initial_deviation"])
    x1, x5 = (np.asarray(c["results"]["beta0"]["initial_deviation"]) for c in results["conditions"])
    np.testing.assert_allclose(x5, 5 * x1, rtol=1e-9, atol=1e-12)  # same draws, scaled
    assert np.all(np.abs(x1) <= [0.01 / 0.05, 0.05 / 0.25, 0.05 / 0.25])  # the paper's perturbation, scaled


def test_metrics_are_consistent(quick_run):
    _, results = quick_run
    assert results["convergence_threshold"] == CONVERGENCE_THRESHOLD
    for c in results["conditions"]:
        for name, r in c["results"].items():
            steps = np.asarray(r["steps"])
            assert r["success_rate"] == pytest.approx(np.mean(steps >= 2))
            assert r["mean_steps"] == pytest.approx(steps.mean())
            assert 0 <= r["convergence_rate"] <= r["success_rate"]
            assert sum(r["failures"].values()) == sum(f is not None for f in r["episode_failure"])
            assert sum(r["failures"].values()) == np.sum(steps < 2)
            assert r["success_interval"] == list(wilson_interval(int(np.sum(steps >= 2)), len(steps)))
            if name == "beta0":
                assert r["mean_abs_beta"] == 0.0
    ref = results["conditions"][0]["results"]["reference"]
    assert ref["mean_abs_beta"] > 0


@pytest.mark.slow
def test_full_suite_runs_on_a_tiny_budget(env_kwargs, tmp_path):
    results = evaluate_main(suite="full", out=str(tmp_path), episodes=1, seed=0, env_kwargs=env_kwargs, max_steps=1,
                            conditions=suite_conditions("full", scales=(1, 20)), plots=False, verbose=False)
    names = [c["name"] for c in results["conditions"]]
    for outputs in ("heuristic", "actuated"):
        assert f"{outputs}/x1/full" in names
        assert f"{outputs}/x1/swapped_asymmetry" in names
    # The reference is designed on the nominal model, once per output set and set of step options:
    # the default friction and the friction condition's, for each of the two output sets.
    assert len(results["methods"]["reference"]["designs"]) == 4
    assert json.loads((tmp_path / "results.json").read_text())["suite"] == "full"


def test_cli_evaluate_prints_the_short_table(env_kwargs, tmp_path, capsys):
    from training.cli import main

    args = ["evaluate", "--episodes", "1", "--seed", "4", "--out", str(tmp_path), "--max-steps", "1", "--no-plots",
            "--env-kwargs", *[f"{k}={v}" for k, v in env_kwargs.items()]]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "heuristic/x1" in printed and "reference" in printed and "beta0" in printed
    assert json.loads((tmp_path / "results.json").read_text())["seeds"] == [4]


def test_methods_are_grouped_by_their_method_name():
    results = {"methods": {"reference": {"group": "reference"}, "ppo": {"group": "ppo"}, "ppo_2": {"group": "ppo"},
                           "residual-ppo": {"group": "residual-ppo"}}}
    assert method_groups(results) == {"reference": ["reference"], "ppo": ["ppo", "ppo_2"],
                                      "residual-ppo": ["residual-ppo"]}


def test_an_agents_method_name_says_how_it_trained():
    from training.evaluation import AgentPolicy

    robots = {"plant_params": [{}, {"m3": 4.4}]}
    assert AgentPolicy(None, algo="sac").method == "sac"
    assert AgentPolicy(None, algo="ppo", residual_scale=0.02).method == "residual-ppo"
    assert AgentPolicy(None, train_env_kwargs={**robots, "history_steps": 2}, algo="sac").method == "sac-mismatch-h2"
    tuned = AgentPolicy(None, train_env_kwargs=robots, algo="sac", started_from="runs/sac/seed0/model.zip")
    assert tuned.method == "sac-mismatch-tuned"
    distilled = AgentPolicy(None, train_env_kwargs={**robots, "history_steps": 2}, algo="sac",
                            distilled_from={"gait": "sac:a", "torso_mass-20%": "sac:b"})
    assert distilled.method == "sac-mismatch-h2-distilled"
    impact = AgentPolicy(None, train_env_kwargs={**robots, "history_steps": 2, "observe_impact": True}, algo="sac",
                         distilled_from={"gait": "sac:a"})
    assert impact.method == "sac-mismatch-h2-impact-distilled"


def test_the_friction_condition_sets_the_friction_coefficient(env_kwargs):
    """At mu = 0.05 the first step of the nominal orbit slips (its friction ratio is 0.35)."""
    from controllers import ZeroAction
    from training.evaluation import run_condition

    kw = {**env_kwargs, "reset_noise": (0.0, 0.0, 0.0)}
    slippery = run_condition(Condition("friction", "heuristic", 1.0, friction=0.05), {"beta0": ZeroAction()}, 1, 0,
                             kw, max_steps=1)["beta0"]
    assert slippery["failures"] == {"slip": 1}


def test_a_mismatched_plant_changes_the_walk(env_kwargs):
    """The mismatch conditions simulate the altered plant in every phase, not only at the
    impacts: a heavier torso moves the section coordinates after one step (it was the nominal
    model's walk, bit for bit, when the phases ignored the plant)."""
    from controllers import ZeroAction
    from training.evaluation import run_condition

    kw = {**env_kwargs, "reset_noise": (0.0, 0.0, 0.0)}
    policies = {"beta0": ZeroAction()}
    nominal = run_condition(Condition("paper"), policies, 2, 0, kw, max_steps=1)["beta0"]
    heavy = run_condition(Condition("mismatch", "heuristic", 1.0, "torso_mass+20%"), policies, 2, 0, kw,
                          max_steps=1)["beta0"]
    assert nominal["mean_steps"] == 1.0  # the nominal orbit from its fixed point
    assert nominal["initial_deviation"] == heavy["initial_deviation"]
    assert heavy["steps"] != nominal["steps"] or heavy["final_deviation"] != nominal["final_deviation"]


def test_pooled_table_pools_the_seeds_episodes():
    from training.evaluation import format_pooled_table

    def run(steps):
        return {"steps": steps, "success_rate": sum(s >= 50 for s in steps) / len(steps)}

    results = {"conditions": [{"name": "c", "results": {"reference": run([50, 50, 50, 3]), "ppo": run([50, 1, 1, 1]),
                                                        "ppo_2": run([50, 50, 1, 1])}}]}
    lines = format_pooled_table(results, {"reference": ["reference"], "ppo": ["ppo", "ppo_2"]})
    ref_low, ref_high = wilson_interval(3, 4)
    low, high = wilson_interval(3, 8)
    assert lines[-1] == (f"| c | 75 % [{100 * ref_low:.0f}, {100 * ref_high:.0f}] | "
                         f"38 % [{100 * low:.0f}, {100 * high:.0f}] |")
    assert lines[2] == "| condition | reference | ppo (2) |"


class _RecordingModel:
    """An SB3-like model that records what it was given and returns zero actions."""

    def __init__(self):
        self.seen: list[np.ndarray] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(obs))
        return np.zeros((len(obs), 6)), state


def test_an_agent_reads_its_own_history_in_its_training_units(env_kwargs):
    """An agent trained with history_steps=1, at half the observation scale and twice the beta
    scale, sees the first 14 entries of an observation that holds 2 earlier steps, with every
    deviation and action converted to its training units."""
    from asym_biped_env.envs.config import EnvConfig
    from training.evaluation import AgentPolicy

    config = EnvConfig.from_kwargs(**env_kwargs, history_steps=2)
    scale = np.asarray(config.observation_scale)
    model = _RecordingModel()
    agent = AgentPolicy(model, train_env_kwargs={"history_steps": 1, "observation_scale": list(2 * scale),
                                                 "beta_scale": 2 * config.beta_scale}).bind(config)
    obs = np.arange(23, dtype=np.float32)[None] / 10
    agent.predict(obs)
    seen = model.seen[0][0]
    assert seen.shape == (14,)
    np.testing.assert_allclose(seen[:3], obs[0, :3] / 2, rtol=1e-6)  # the current deviation
    np.testing.assert_allclose(seen[3:5], obs[0, 3:5])  # the stance
    np.testing.assert_allclose(seen[5:8], obs[0, 5:8] / 2, rtol=1e-6)  # the earlier step's deviation
    np.testing.assert_allclose(seen[8:14], obs[0, 8:14] / 2, rtol=1e-6)  # and its action


def test_a_condition_gives_every_agent_the_history_it_trained_with(env_kwargs):
    from training.evaluation import AgentPolicy, run_condition

    model = _RecordingModel()
    agent = AgentPolicy(model, train_env_kwargs={"history_steps": 2})
    run_condition(Condition("paper"), {"reference": "reference", "agent": agent}, 2, 0, env_kwargs, max_steps=1)
    assert model.seen[0].shape == (2, 23)


def test_an_agent_that_observed_the_impact_reads_its_rates_after_any_history(env_kwargs):
    """An agent trained with history_steps=1 and observe_impact, in an env with 2 earlier steps:
    it sees its own 14 entries, then the env's 8 impact entries (at half the rate scale, in its
    training units); without the impact entries in the env it is refused."""
    from asym_biped_env.envs.config import EnvConfig
    from training.evaluation import AgentPolicy

    config = EnvConfig.from_kwargs(**env_kwargs, history_steps=2, observe_impact=True)
    scale = np.asarray(config.observation_scale)
    model = _RecordingModel()
    agent = AgentPolicy(model, train_env_kwargs={"history_steps": 1, "observe_impact": True,
                                                 "observation_scale": list(2 * scale)}, path="impact-agent")
    obs = np.arange(31, dtype=np.float32)[None] / 10
    with pytest.raises(ValueError, match="impact-agent trained with observe_impact=True: it needs an env"):
        agent.predict(obs)  # not bound: where the impact entries are is unknown
    agent.bind(config).predict(obs)
    seen = model.seen[0][0]
    assert seen.shape == (22,)
    np.testing.assert_allclose(seen[3:5], obs[0, 3:5])  # the stance
    np.testing.assert_allclose(seen[14:], obs[0, 23:31] / 2, rtol=1e-6)  # the impact's rates
    with pytest.raises(ValueError, match="needs an env with observe_impact=True"):
        agent.bind(EnvConfig.from_kwargs(**env_kwargs, history_steps=2)).predict(obs[:, :23])


def test_a_condition_observes_the_impact_for_an_agent_that_needs_it(env_kwargs):
    from training.evaluation import AgentPolicy, run_condition

    model = _RecordingModel()
    agent = AgentPolicy(model, train_env_kwargs={"observe_impact": True})
    run_condition(Condition("paper"), {"reference": "reference", "agent": agent}, 2, 0, env_kwargs, max_steps=1)
    assert model.seen[0].shape == (2, 13)


# ------------------------------------------------------- --env-kwargs messages
BAD_ENV_KWARGS = [
    ("reset_noise=0.1,0.5", "reset_noise", "3 numbers >= 0", "--env-kwargs reset_noise=0.01,0.05,0.05"),
    ("reset_noise=(0.1,", "reset_noise", "3 numbers >= 0", "--env-kwargs reset_noise=0.01,0.05,0.05"),
    ("beta_scale=abc", "beta_scale", "positive number", "--env-kwargs beta_scale=0.3"),
    ("history_steps=1.5", "history_steps", "whole number of steps in 0..10", "--env-kwargs history_steps=2"),
    ("observe_impact=yes", "observe_impact", "True or False", "--env-kwargs observe_impact=True"),
    ("plant_params=3", "plant_params", "a dict of the BipedParams fields", "--env-kwargs plant_params=\"{'m3': 4.4}\""),
    ("observation_scale=0,1,1", "observation_scale", "3 positive numbers", "observation_scale=0.05,0.25,0.25"),
    ("mode=rk4", "mode", "one of ('hzd', 'full')", "--env-kwargs mode=full"),
    ("reset_scale_range=3", "reset_scale_range", "(low, high)", "--env-kwargs reset_scale_range=0.1,10.0"),
    ("resetnoise=0.1", "resetnoise", "expected some of", "reset_noise"),
    ("nokey", "key=value", "found 'nokey'", "for example --env-kwargs reset_noise=0.01,0.05,0.05"),
]


@pytest.mark.parametrize("item, key, expected, example", BAD_ENV_KWARGS, ids=[b[0] for b in BAD_ENV_KWARGS])
def test_a_bad_env_kwarg_names_the_key_what_it_expects_and_an_example(item, key, expected, example):
    with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
        parse_env_kwargs([item])
    message = str(exc.value)
    assert key in message and expected in message and example in message, message


def test_a_bad_reset_noise_from_python_names_the_key(env_kwargs):
    """run_condition checks reset_noise before scaling it (it once ended in numpy's broadcast error)."""
    from asym_biped_env.envs.config import EnvArgumentError
    from controllers import ZeroAction
    from training.evaluation import run_condition

    with pytest.raises(EnvArgumentError, match=r"reset_noise must be a number or 3 numbers.*for example reset_noise="):
        run_condition(Condition("paper"), {"beta0": ZeroAction()}, 1, 0, {**env_kwargs, "reset_noise": (0.1, 0.5)})


def test_parse_env_kwargs_keeps_the_values_as_given():
    assert parse_env_kwargs(["reset_noise=0.01,0.05,0.05", "observe_impact=true", "plant_params={'m3': 4.4}"]) == {
        "reset_noise": (0.01, 0.05, 0.05), "observe_impact": True, "plant_params": {"m3": 4.4}}


# ------------------------------------------------------------ one home per name
def test_the_evaluation_facade_re_exports_each_modules_own_objects():
    import training.evaluation as facade
    from training import agents, conditions, report, robots, rollout

    homes = (agents, conditions, report, rollout)
    for name in facade.__all__:
        owners = [m for m in homes if name in m.__all__]
        assert len(owners) == 1, (name, owners)
        assert getattr(facade, name) is getattr(owners[0], name)
    assert conditions.MISMATCHES is robots.MISMATCHES and set(robots.ROBOTS) == {robots.GAIT_ROBOT, *MISMATCHES}


def test_the_robots_are_named_once():
    from training import distill, robots

    assert distill.GAIT_ROBOT is robots.GAIT_ROBOT and distill.robot_fields is robots.robot_fields
    assert robots.LIGHTER == (robots.LIGHTER_TORSO, robots.SHORTER_LEGS)
    assert robots.HEAVIER == (robots.HEAVIER_TORSO, robots.LONGER_LEGS)
    assert set(MISMATCHES) == {*robots.LIGHTER, *robots.HEAVIER, robots.SWAPPED_ASYMMETRY, *robots.SMALL_ERRORS}


def test_the_identifying_reference_is_a_method_that_walks_a_leg_error(env_kwargs):
    """``reference:identified`` (the evaluation's reference) and ``reference:lqr`` through the
    evaluation: the condition observes the impact, each robot's memory passes from step to step,
    and a half-percent longer thigh walks where the LQR slips (these seeds: in its first 2 steps)."""
    from training.evaluation import load_agent, run_condition

    policy = load_agent("reference:identified")
    assert policy.method == "reference-identified" and policy.observe_impact
    lqr = load_agent("reference:lqr")
    res = run_condition(Condition("model_error", mismatch="L4+0.5%"),
                        {"reference": "reference", "identified": policy, "lqr": lqr}, 3, 1, env_kwargs, max_steps=12)
    assert res["lqr"]["mean_steps"] <= 2.0
    assert res["identified"]["success_rate"] == 1.0
    assert res["reference"]["steps"] == res["identified"]["steps"]  # the default reference is that design
    with pytest.raises(ValueError, match="reference:DESIGN needs one of"):
        load_agent("reference:pid")


def test_the_full_orders_own_settings_apply_to_the_full_order_conditions():
    """``--env-kwargs epsilon=0.02`` reaches the full-order conditions; the hzd ones run without it
    (in hzd it would be refused: the zero dynamics has no inner loop)."""
    full = condition_env_kwargs(Condition("model_error", mismatch="torso_mass+5%", mode="full"), {"epsilon": 0.02})
    hzd = condition_env_kwargs(Condition("model_error", mismatch="torso_mass+5%"), {"epsilon": 0.02, "kp": 2.0})
    assert full["epsilon"] == 0.02 and full["mode"] == "full"
    assert "epsilon" not in hzd and "kp" not in hzd and hzd["mode"] == "hzd"


def test_the_reference_cache_tells_gaits_built_in_memory_apart():
    """Two gaits share a cached reference only when their orbit and constraints agree: the same
    gait twice is one reference; the same outputs on a Bezier moved by 1e-9 rad are another, with
    no file (source "") or with the file's name kept."""
    from dataclasses import replace

    from asym_biped_env.envs.config import EnvConfig
    from asym_biped_env.model.biped import Stance
    from training.agents import cached_reference

    gait = replace(load_gait(), source="")
    left = gait.phases[Stance.LEFT]
    moved = replace(gait, phases={**gait.phases, Stance.LEFT: replace(left, alpha=left.alpha + 1e-9)})
    first = cached_reference(EnvConfig.from_kwargs(gait=gait, mode="hzd"), design="lqr")
    assert cached_reference(EnvConfig.from_kwargs(gait=replace(gait), mode="hzd"), design="lqr") is first
    other = cached_reference(EnvConfig.from_kwargs(gait=moved, mode="hzd"), design="lqr")
    assert other is not first and other.gait is moved
    filed = load_gait()
    moved_filed = replace(filed, phases={**filed.phases, Stance.LEFT: replace(left, alpha=left.alpha + 1e-9)})
    on_file = cached_reference(EnvConfig.from_kwargs(gait=filed, mode="hzd"), design="lqr")
    assert cached_reference(EnvConfig.from_kwargs(gait=moved_filed, mode="hzd"), design="lqr") is not on_file
