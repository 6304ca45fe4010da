"""experiments/: the research studies run, on tiny budgets, and their pieces do what they say.

The studies are scripts (``python experiments/<study>.py``), not a package: each test imports
one from its file.
"""

from __future__ import annotations

import importlib.util
import json
import pathlib
import re
import sys
from types import ModuleType

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"


def _experiment(name: str) -> ModuleType:
    """experiments/<name>.py, imported from its file."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # a dataclass of the study looks its module up there
    spec.loader.exec_module(module)
    return module


def test_the_index_has_an_entry_for_every_study_and_names_files_that_exist():
    index = (EXPERIMENTS / "README.md").read_text()
    for study in sorted(EXPERIMENTS.glob("*.py")):
        assert f"## {study.name}\n" in index, f"experiments/README.md has no entry for {study.name}"
        assert f"python experiments/{study.name}" in index, f"the index gives no command for {study.name}"
    named = set(re.findall(r"`((?:docs|training)/[^`\s]+)`", index))
    assert "docs/results/walk-on/summary.md" in named
    missing = sorted(path for path in named if not _exists(path))
    assert not missing, f"experiments/README.md names files that do not exist: {missing}"


def _exists(path: str) -> bool:
    """Whether ``path`` (relative to the repository, with a ``*`` glob or a ``{a,b}`` choice) names files."""
    choice = re.fullmatch(r"(.*)\{(.*)\}(.*)", path)
    if choice:
        return all(_exists(choice[1] + option + choice[3]) for option in choice[2].split(","))
    return any(ROOT.glob(path)) if "*" in path else (ROOT / path).exists()


def test_rl_pipeline_starts_a_run_once_the_runs_it_needs_have_finished(tmp_path):
    study = _experiment("rl_pipeline")
    assert study._needs("sac-mismatch-h2-impact-distilled") == {"sac", "sac-lighter-torso", "sac-shorter-legs"}
    assert study._needs("sac-mismatch-tuned") == {"sac"} and study._needs("sac") == set()
    pending = [("sac-mismatch-tuned", 0), ("sac", 0)]
    assert study._next_ready(tmp_path, pending, running=[]) == ("sac", 0)
    assert study._next_ready(tmp_path, pending, running=["sac seed 0"]) is None  # wait for it
    with pytest.raises(SystemExit, match=r"sac-mismatch-tuned seed 0 needs \['sac'\] seed 0 first"):
        study._next_ready(tmp_path, pending, running=[])
    (tmp_path / "sac" / "seed0").mkdir(parents=True)
    (tmp_path / "sac" / "seed0" / "done.json").write_text("{}")
    assert study._next_ready(tmp_path, pending, running=[]) == ("sac-mismatch-tuned", 0) and pending == []


def test_rl_pipeline_ships_the_shipped_agents_and_needs_only_its_own_methods():
    from training.evaluation import pretrained_names

    study = _experiment("rl_pipeline")
    assert set(study.SHIPPED) == set(pretrained_names())  # training/agents/ holds exactly what the stage ships
    assert all(study.METHODS[name].evaluated for name in study.SHIPPED)
    for name in study.METHODS:
        assert study._needs(name) <= set(study.METHODS), name
    teachers = study.METHODS["sac-mismatch-h2-impact-distilled"].distill.teachers
    assert teachers == {"gait": "sac", "torso_mass-20%": "sac-lighter-torso", "leg_lengths-5%": "sac-shorter-legs"}


@pytest.mark.slow
def test_rl_pipeline_trains_resumes_ships_and_evaluates_on_a_tiny_budget(env_kwargs, tmp_path):
    """experiments/rl_pipeline.py end to end with every run cut to a few hundred steps."""
    if env_kwargs:
        pytest.skip("rl_pipeline trains on the shipped gait")
    pytest.importorskip("stable_baselines3")
    yaml = pytest.importorskip("yaml")
    study = _experiment("rl_pipeline")
    args = ["--out", str(tmp_path / "runs"), "--steps-scale", "3e-4", "--agents-dir", str(tmp_path / "agents"),
            "--results", str(tmp_path / "results"), "--figure", str(tmp_path / "curves.png"), "--episodes", "1",
            "--suite", "paper"]
    assert study.main([*args, "--stage", "train"]) == 0
    done = {(p.parent.parent.name, p.parent.name) for p in (tmp_path / "runs").glob("*/*/done.json")}
    assert done == {(method, f"seed{seed}") for method, spec in study.METHODS.items() for seed in spec.seeds}
    impact = yaml.safe_load((tmp_path / "runs" / "sac-mismatch-h2-impact-distilled" / "seed1" / "config.yml")
                            .read_text())
    assert impact["distilled_from"] == {
        robot: f"sac:{tmp_path / 'runs' / teacher / 'seed1'}"
        for robot, teacher in study.METHODS["sac-mismatch-h2-impact-distilled"].distill.teachers.items()}
    assert impact["env_kwargs"]["observe_impact"] is True and impact["distill"]["weights"] == {"gait": 2.0}

    tuned = yaml.safe_load((tmp_path / "runs" / "sac-mismatch-tuned" / "seed0" / "config.yml").read_text())
    assert tuned["started_from"] == str(tmp_path / "runs" / "sac" / "seed0" / "model.zip")
    assert tuned["total_timesteps"] == study._total_steps("sac", 3e-4) + study._steps("sac-mismatch-tuned", 3e-4)
    assert study.main(args) == 0  # every run is done: the train stage is skipped, the rest runs
    assert sorted(p.name for p in (tmp_path / "agents").iterdir()) == sorted(study.SHIPPED)
    for method in study.SHIPPED:
        shipped = tmp_path / "agents" / method
        assert (shipped / "model.zip").exists() and (shipped / "config.yml").exists()
        selection = json.loads((shipped / "selection.json").read_text())
        assert selection["best_seed"] in study.METHODS[method].seeds
    results = json.loads((tmp_path / "results" / "results.json").read_text())
    groups = {info["group"] for info in results["methods"].values()}
    assert groups == {"reference", "beta0", *(m for m, spec in study.METHODS.items() if spec.evaluated)}
    assert set(results["aggregates"]) == groups


def test_mismatch_reach_searches_beta_sequences(tmp_path):
    """The mismatch-reach study runs on a tiny budget and reports each stage's outcomes."""
    study = _experiment("mismatch_reach")
    out = tmp_path / "reach.json"
    assert study.main(["--beam", "2", "--branch", "3", "--steps", "2", "--mismatch", "torso_mass-20%",
                       "--first-step", "4", "--json", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    stage = row["stages"][0]
    assert stage["tried"] == 3 and stage["valid"] + sum(stage["failures"].values()) == 3
    assert row["steps_reached"] == sum(s["valid"] > 0 for s in row["stages"])
    first = row["first_step"]
    assert first["tried"] == 4 and first["valid_both"] <= min(first["valid_gait"], first["valid_mismatch"])
    assert first["valid_gait"] >= 3  # 99 % of such betas are valid on the gait's own robot (8192 drawn)


def test_mismatch_reach_walks_param_noise_episodes_on_the_gait_it_is_given():
    """--gait reaches the env: an unknown gait is refused by name before any search."""
    study = _experiment("mismatch_reach")
    with pytest.raises(ValueError, match="no-such-gait"):
        study.main(["--param-noise", "0.01", "--seeds", "0", "--beam", "2", "--branch", "2", "--steps", "1",
                    "--gait", "no-such-gait"])


def test_violation_floor_is_a_relaxation_of_the_envs_limits():
    """Every beta sequence the env walks has a violation <= 0 (so a floor above 0 rules the
    steps out), the gait's own robot walks beta = 0 within its limits, and the floor search
    returns a sequence no worse than its start."""
    from asym_biped_env.envs.config import EnvConfig
    from asym_biped_env.model.biped import BipedModel

    study = _experiment("mismatch_reach")
    config = EnvConfig.from_kwargs()
    gait, options = config.loaded_gait, config.step_options()
    plant = BipedModel(gait.params)
    q_plus, dq_plus = study._nominal_start(plant, gait)
    betas = np.random.default_rng(3).uniform(-0.3, 0.3, (24, 2, 6))
    betas[0] = 0.0
    violation = study.sequence_violation(plant, gait, options, q_plus, dq_plus, betas)
    walked = study.steps_walked(plant, gait, options, q_plus, dq_plus, betas)
    assert violation[0] < 0 and walked[0] == 2
    assert np.all(violation[walked == 2] <= 0)
    assert np.any(violation > 0)  # the box holds betas that break the limits
    floor = study.violation_floor(plant, gait, options, q_plus, dq_plus, 2, 0.3, population=8, generations=2,
                                  restarts=1)
    assert floor["floor"] <= violation[0] and floor["walked_with_env_limits"] == 2


def test_c1c2_gait_starts_from_a_handed_over_orbit_and_refuses_a_bad_sigma(tmp_path, capsys):
    """The study's start is the orbit's states and left Bezier rows in the checkpoint format the
    pipeline resumes from; an unknown orbit and a non-positive --min-sigma are refused by name."""
    from asym_biped_env.gait import pipeline
    from asym_biped_env.gait.design import GaitDesignProblem

    study = _experiment("c1c2_gait")
    start = study.orbit_checkpoint("runC1C2")
    orbit = {o["name"]: o for o in json.loads(study.ORBITS.read_text())["orbits"]}["runC1C2"]
    problem = GaitDesignProblem(pipeline.BipedParams(), np.r_[orbit["x1_minus"]["q"], orbit["x1_minus"]["dq"]],
                                free_x1=True)
    vector = pipeline._start_vector(problem, start)
    assert np.array_equal(vector[:16], np.r_[orbit["x2_minus"]["q"], orbit["x2_minus"]["dq"]])
    assert np.array_equal(vector[16:28], np.r_[orbit["alpha_1_2"], orbit["alpha_1_3"]])
    with pytest.raises(ValueError, match="runC1C2c"):
        study.orbit_checkpoint("runC1C2c")
    with pytest.raises(SystemExit):
        study.main(["--out", str(tmp_path), "--min-sigma", "0"])
    assert "--min-sigma must be positive" in capsys.readouterr().err


def test_walk_on_draws_candidates_and_counts_shared_first_steps():
    study = _experiment("walk_on")
    own = {"gait": np.full(6, 0.4), "torso_mass-20%": np.full(6, -0.4), "leg_lengths-5%": np.full(6, 0.1)}
    first = study.candidate_first_steps(np.random.default_rng(0), own, 40)
    assert first.shape == (40, 6) and np.all(np.abs(first) <= 1.0)
    # the teachers' own, zero, then 0.25 SAC + 0.75 specialist
    np.testing.assert_allclose(first[:5], [own["gait"], own["torso_mass-20%"], own["leg_lengths-5%"], np.zeros(6),
                                           np.full(6, -0.2)])
    with pytest.raises(ValueError, match="candidates must be at least 7"):
        study.candidate_first_steps(np.random.default_rng(0), own, 6)
    # four first steps: the gait's robot walks on from 0 and 1, the lighter torso from 1, 2 and 3
    first = np.linspace(-0.5, 0.5, 4)[:, None] * np.ones(6)
    one = study.summarise_start(np.zeros(3), first, {"gait": np.array([6, 6, 0, -1]),
                                                     "torso_mass-20%": np.array([1, 6, 6, 6])}, 6)
    assert one["walk_on"] == {"gait": 2, "torso_mass-20%": 3}
    assert one["shared_with_gait"] == {"torso_mass-20%": 1}
    assert one["reach_after_gait_walk_on"] == {"torso_mass-20%": 6}
    assert one["gait_reach_after_walk_on"] == {"torso_mass-20%": 6}
    np.testing.assert_allclose(one["walk_on_action_range"]["gait"], [np.full(6, -0.5), np.full(6, -0.167)])
    other = study.summarise_start(np.zeros(3), first[:2], {"gait": np.array([6, 0]),
                                                           "torso_mass-20%": np.array([2, 6])}, 6)
    assert other["shared_with_gait"] == {"torso_mass-20%": 0} and other["reach_after_gait_walk_on"] == {
        "torso_mass-20%": 2}
    total = study.summary([one, other])["torso_mass-20%"]
    assert (total["starts"], total["walk_on"], total["walk_on_gait"], total["shared"]) == (2, 2, 2, 1)
    assert total["shared_interval"][0] < 0.5 < total["shared_interval"][1]


def test_walk_on_walks_the_guide_and_searches_beyond_it(env_kwargs):
    """Guided by the reference, the gait's robot walks on from the reference's own first step,
    and the beam search finds at least one further step wherever the guide does."""
    from asym_biped_env.envs.config import EnvConfig
    from training.evaluation import reference_policy

    study = _experiment("walk_on")
    config = EnvConfig.from_kwargs(**env_kwargs)
    guide = reference_policy(config.loaded_gait, config, "lqr")  # the study's guide: the LQR
    robots = {name: study.Robot(name, guide, 0, env_kwargs) for name in ("gait", *study.LIGHTER)}
    rng = np.random.default_rng(3)
    first, reach = study.walk_on_from(robots, np.zeros(3), 8, 2, rng, beam=None)
    assert first.shape == (8, 6) and set(reach) == set(robots)
    assert reach["gait"][0] == 2  # the reference's own first step, then the reference: it walks on
    assert all(np.all((-1 <= r) & (r <= 2)) for r in reach.values())
    _, searched = study.walk_on_from(robots, np.zeros(3), 8, 2, np.random.default_rng(3), beam=(2, 3))
    np.testing.assert_array_equal(searched["gait"] == -1, reach["gait"] == -1)  # the same first steps fail
    assert np.all(searched["gait"] >= reach["gait"])  # the search adds to the guide's own walk
    differences = study.impact_rate_differences(robots, np.zeros((2, 3)))
    assert set(differences) == set(study.LIGHTER)
    lighter = differences["torso_mass-20%"]
    np.testing.assert_allclose(lighter["min"], lighter["max"])  # the same start twice
    assert np.abs(lighter["mean"]).max() > 0.05  # a lighter torso changes the impact


@pytest.mark.parametrize("observe_impact", [False, True], ids=["z-and-history", "with-impact-rates"])
def test_branched_walkers_step_like_the_robots_they_copy(env_kwargs, observe_impact):
    """walk_on's branch_walkers copies robots (model and every entry of Walkers.ROBOT_STATE): the
    copies observe and step as the originals would, and stepping them leaves the originals alone."""
    from asym_biped_env.envs.config import EnvConfig
    from asym_biped_env.envs.core import Walkers

    study = _experiment("walk_on")
    config = EnvConfig.from_kwargs(history_steps=1, observe_impact=observe_impact, **env_kwargs)
    parent = Walkers(config, 3)
    parent.reset(np.arange(3), np.random.default_rng(0), perturbation=np.diag([0.005, 0.02, -0.02]))
    betas = 0.002 * np.random.default_rng(1).uniform(-1.0, 1.0, (3, 6))  # small: every step below is valid
    assert all(f is None for f in parent.step(betas)["failure"])  # a step: the histories are filled
    child = study.branch_walkers(parent, [2, 0, 0])
    assert child.n == 3 and child.models == [parent.models[i] for i in (2, 0, 0)]
    np.testing.assert_array_equal(child.observation(), parent.observation()[[2, 0, 0]])
    before = parent.q_minus.copy()
    assert all(f is None for f in child.step(betas)["failure"])
    np.testing.assert_array_equal(parent.q_minus, before)  # the originals did not move
    parent.step(betas[:2], idx=np.array([2, 0]))
    np.testing.assert_allclose(child.z_prev[:2], parent.z_prev[[2, 0]], rtol=0, atol=5e-6)
    np.testing.assert_allclose(child.observation()[:2], parent.observation()[[2, 0]], rtol=0, atol=1e-4)
    assert np.abs(child.z_prev[2] - child.z_prev[1]).max() > 1e-6  # the same robot, another beta


def test_own_orbit_walks_a_param_noise_episode_around_its_robots_orbit():
    """--param-noise: episode 2's robot (its leg-length difference moved 0.27 %) has an own orbit
    near the gait's, and the reference around it walks that episode; the table counts it."""
    import gymnasium as gym

    study = _experiment("own_orbit")
    row = study.walk_param_noise(gym.make("AsymBiped-v0", param_noise=0.01), 2)
    assert row["orbit_found"] and row["walked"] and row["orbit_offset_boxes"] < 1.0
    assert 0.1 < abs(row["leg_difference_moved"]) < 0.5
    table = study.param_noise_table([row, {**row, "leg_difference_moved": 1.5, "walked": False}])
    assert "| 0-0.5 % | 1 | 1 | 1 |" in table and "| 1-2 % | 1 | 1 | 0 |" in table and "| all | 2 | 2 | 1 |" in table


def test_identified_target_recovers_a_mass_error_from_the_impact():
    """The impact residual of a robot 5 % heavier in the torso identifies most of that error's
    shift of the robot's own orbit (measured 60-70 % of it from one impact at z*)."""
    from asym_biped_env import load_gait
    from asym_biped_env.identification import impact_rates
    from asym_biped_env.model import Stance

    study = _experiment("identified_target")
    gait = load_gait()
    sens = study.sensitivities(gait)
    assert sens["S"].shape == (18, 11) and sens["G_left"].shape == sens["G_right"].shape == (8, 11)
    dp = np.zeros(11)
    dp[study.FIELDS.index("m3")] = 0.05
    z = gait.z_star(Stance.RIGHT)
    residual = impact_rates(gait, Stance.RIGHT, z, dp)[0] - impact_rates(gait, Stance.RIGHT, z)[0]
    assert np.max(np.abs(residual)) > 1e-3  # rad/s: the impact shows the heavier torso
    shift, identified = sens["S"] @ dp, sens["S"] @ study.identify(sens["G_right"], residual)
    assert np.dot(identified, shift) / np.dot(shift, shift) > 0.4


def test_receding_search_walks_an_episode_knowing_the_robot_and_as_the_predictive_reference():
    """The study's driver: an episode walked knowing the robot reports how each step was chosen;
    ``--knows impacts`` is design="predictive" walked through predict; bad arguments are refused."""
    import gymnasium as gym

    from controllers import EventBasedController

    study = _experiment("receding_reach")
    env = gym.make("AsymBiped-v0", observe_impact=True, param_noise=0.01)
    policy = EventBasedController.from_env(env, design="identified")
    row = study.walk_episode(env, policy, 3, "robot", 2, steps=2)
    assert row["seed"] == 3 and row["walked"] == 2 and row["failure"] is None and row["own_orbit"]
    assert set(row["first_searches"]) <= {"l", "t", "s"} and len(row["first_searches"]) == 2
    predictive = EventBasedController.from_env(env, design="predictive")
    row = study.walk_episode(env, predictive, 3, "impacts", 3, steps=2)
    assert row["walked"] == 2 and row["failure"] is None
    assert "| all | 1 | - | 0 |" in study.table([row])
    with pytest.raises(SystemExit):
        study.main(["--horizon", "0"])
    with pytest.raises(SystemExit):
        study.main(["--knows", "impacts", "--horizon", "2"])
    with pytest.raises(SystemExit):
        study.main(["--observation-clip", "0"])


def test_predictive_reference_runs_a_condition_beside_the_reference_and_resumes(tmp_path, capsys):
    """One nominal episode: both methods walk it; the JSON row is kept and a second call skips
    it; an unknown condition is refused by name."""
    study = _experiment("predictive_reference")
    assert study.condition("param_noise0.01", "hzd").param_noise == 0.01
    assert study.condition("L4-0.5%", "full").mismatch == "L4-0.5%"
    out = tmp_path / "rows.json"
    assert study.main(["--conditions", "nominal", "--episodes", "1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert rows["nominal"]["predictive"]["successes"] == rows["nominal"]["reference"]["successes"] == 1
    assert "| nominal | 100 % [21, 100] | 100 % [21, 100] |" in capsys.readouterr().out
    assert study.main(["--conditions", "nominal", "--json", str(out)]) == 0  # resumed: nothing run
    assert "nominal:" not in capsys.readouterr().out
    with pytest.raises(SystemExit):
        study.main(["--conditions", "torso_mass+7%"])
