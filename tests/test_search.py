"""``asym-biped search``: an optuna study that trains through ``train``, resumes, and writes zoo YAML."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("yaml")
optuna = pytest.importorskip("optuna")

from training.search import run_search, write_best
from training.train import load_hyperparams


@pytest.mark.slow
@pytest.mark.ci_subset
def test_search_trains_scores_resumes_and_writes_the_best(env_kwargs, tmp_path):
    if env_kwargs:
        pytest.skip("the search trains on the shipped gait")
    storage = f"sqlite:///{tmp_path / 'search.db'}"
    quiet = dict(log=lambda *a: None, objective_episodes=2)
    study = run_search("ppo", storage, 1, 256, tmp_path / "runs", **quiet)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE]
    figures = study.trials[0].user_attrs["figures"]
    assert 0.0 <= figures["score"] <= 1.0 and set(figures["per_scale"]) == {"x1", "x3", "x5"}
    assert (tmp_path / "runs" / "ppo" / "trial_000" / "model.zip").exists()
    # The same command continues the same study (a second process, or after a stop).
    study = run_search("ppo", storage, 1, 256, tmp_path / "runs", seed=1, **quiet)
    assert len(study.trials) == 2
    best = study.best_trial
    path = write_best(study, tmp_path / "best.yml")
    text = path.read_text()
    assert "2 complete trials of 256 walking steps" in text and f"Best: {best.value:.3f}" in text
    hp = load_hyperparams("ppo", path)
    assert hp["learning_rate"] == pytest.approx(best.params["learning_rate"])
    assert hp["n_steps"] == best.params["n_steps"] and hp["n_envs"] == 64
    assert f"log_std_init={best.params['log_std_init']:.3f}" in hp["policy_kwargs"]


def test_search_refuses_bad_settings(tmp_path):
    with pytest.raises(ValueError, match="algo must be one of"):
        run_search("td3", f"sqlite:///{tmp_path / 's.db'}", 1, 10, tmp_path)
    with pytest.raises(ValueError, match="optuna RDB URL"):
        run_search("ppo", str(tmp_path / "s.db"), 1, 10, tmp_path)
    with pytest.raises(ValueError, match="positive"):
        run_search("ppo", f"sqlite:///{tmp_path / 's.db'}", 0, 10, tmp_path)
