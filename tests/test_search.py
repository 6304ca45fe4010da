"""``asym-biped search``: an optuna study that trains through ``train``, resumes, writes zoo YAML
without silently replacing a better file, and runs as several workers started together on a
fresh sqlite file or PostgreSQL database."""

from __future__ import annotations

import contextlib
import glob
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("yaml")
optuna = pytest.importorskip("optuna")

import training.search
from training.cli import main
from training.search import HYPERPARAMS_DIR, recorded_best, run_search, write_best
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


def _study_with_best(value: float, name: str = "ppo") -> optuna.Study:
    """An in-memory study with one complete trial of objective ``value`` (no training)."""
    study = optuna.create_study(study_name=name, direction="maximize")
    study.set_user_attr("algo", "ppo")
    study.set_user_attr("residual", False)
    study.set_user_attr("budget", {"timesteps_per_trial": 64, "objective_episodes": 1,
                                   "training_env_kwargs": {"reset_scale_range": [0.1, 10.0]}})
    hp = {**load_hyperparams("ppo"), "learning_rate": 1e-3}
    study.add_trial(optuna.trial.create_trial(value=value, user_attrs={"hyperparams": hp}))
    return study


def test_the_shipped_files_record_their_best_objective():
    assert recorded_best(HYPERPARAMS_DIR / "ppo.yml") == pytest.approx(0.529)
    assert recorded_best(HYPERPARAMS_DIR / "a2c.yml") is None  # not found by a search
    assert recorded_best(HYPERPARAMS_DIR / "no-such-file.yml") is None


def test_write_best_refuses_to_replace_a_better_file_unless_forced(tmp_path):
    path = write_best(_study_with_best(0.5), tmp_path / "best.yml")
    assert recorded_best(path) == pytest.approx(0.5)
    shipped = path.read_text()
    with pytest.raises(ValueError, match=r"records a best objective of 0\.500, better than this study's 0\.018"):
        write_best(_study_with_best(0.018), path)
    assert path.read_text() == shipped
    write_best(_study_with_best(0.5004), path)  # as good, to the header's 3 decimals: replaced
    write_best(_study_with_best(0.018), path, force=True)
    assert recorded_best(path) == pytest.approx(0.018)
    assert load_hyperparams("ppo", path)["learning_rate"] == pytest.approx(1e-3)


def test_search_write_needs_a_path_and_says_what_it_replaced(tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["search", "--write"])
    assert stop.value.code == 2 and "--write: expected one argument" in capsys.readouterr().err
    shipped_dir = tmp_path / "hyperparams"  # stands for training/hyperparams
    shipped_dir.mkdir()
    shutil.copy(HYPERPARAMS_DIR / "ppo.yml", shipped_dir / "ppo.yml")
    monkeypatch.setattr(training.search, "HYPERPARAMS_DIR", shipped_dir)
    before = (shipped_dir / "ppo.yml").read_text()
    with pytest.raises(ValueError, match=r"records a best objective of 0\.529"):
        training.search.write_best_described(_study_with_best(0.018), shipped_dir / "ppo.yml")
    assert (shipped_dir / "ppo.yml").read_text() == before
    line = training.search.write_best_described(_study_with_best(0.6), shipped_dir / "ppo.yml")
    assert line == (f"wrote {shipped_dir / 'ppo.yml'}: trial 0's hyper-parameters, objective 0.600, replacing the "
                    "shipped hyper-parameter file that recorded best 0.529")
    line = training.search.write_best_described(_study_with_best(0.6), tmp_path / "new.yml")
    assert line == f"wrote {tmp_path / 'new.yml'}: trial 0's hyper-parameters, objective 0.600"


@pytest.mark.parametrize("url", ["postgresql://user@127.0.0.1:1/db", "postgresql+psycopg2://user@127.0.0.1:1/db"])
def test_a_missing_database_driver_names_the_package_and_the_extra(url, monkeypatch, capsys):
    for module in ("psycopg", "psycopg2"):  # their imports fail as if they were not installed
        monkeypatch.setitem(sys.modules, module, None)
    assert main(["search", "--create", "--storage", url]) == 1
    err = capsys.readouterr().err
    assert "asym-biped search: error: a postgresql:// storage needs a database driver (module psycopg" in err
    assert "install psycopg[binary] and psycopg2-binary with the 'postgres' extra: " in err
    assert '`pip install "asym-biped[postgres]"`' in err


def test_create_makes_the_tables_and_the_study_once(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'search.db'}"
    assert main(["search", "--create", "--storage", storage]) == 0
    assert f"study 'ppo' is ready in {storage} (0 trials so far; the reference policy scores" in capsys.readouterr().out
    study = optuna.load_study(study_name="ppo", storage=storage)
    assert study.user_attrs["algo"] == "ppo" and 0.0 < study.user_attrs["reference_score"]["score"] <= 1.0
    assert main(["search", "--create", "--storage", storage]) == 0  # again: the same study, nothing lost
    assert optuna.get_all_study_names(storage) == ["ppo"]
    with pytest.raises(SystemExit):
        main(["search", "--create", "--write", str(tmp_path / "x.yml")])


# Two workers started together on a fresh database. Each imports everything first and waits
# for the other at a file barrier, so that both create the database's tables at the same
# moment (optuna's schema-creation race).
WORKER = """
import pathlib, sys, time
import optuna, sqlalchemy
from training.search import run_search
storage, out, seed, trials, barrier = sys.argv[1:]
if storage.startswith("postgresql"):
    import psycopg2
barrier = pathlib.Path(barrier)
(barrier / f"ready-{seed}").touch()
deadline = time.monotonic() + 120
while len(list(barrier.glob("ready-*"))) < 2 and time.monotonic() < deadline:
    time.sleep(0.001)
run_search("ppo", storage, int(trials), 64, out, seed=int(seed), objective_episodes=1)
"""
TRIALS_PER_WORKER = 2


def _run_two_workers_at_once(storage: str, tmp_path: pathlib.Path) -> None:
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    workers = [subprocess.Popen([sys.executable, "-c", WORKER, storage, str(tmp_path / "runs"), str(seed),
                                 str(TRIALS_PER_WORKER), str(barrier)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True) for seed in (0, 1000)]
    outputs = [worker.communicate(timeout=600)[0] for worker in workers]
    for worker, output in zip(workers, outputs):
        assert worker.returncode == 0, output
    study = optuna.load_study(study_name="ppo", storage=storage)
    assert len(study.trials) == 2 * TRIALS_PER_WORKER  # every trial recorded, none lost
    assert {t.state for t in study.trials} == {optuna.trial.TrialState.COMPLETE}
    assert sorted(t.number for t in study.trials) == list(range(2 * TRIALS_PER_WORKER))


@pytest.mark.slow
@pytest.mark.ci_subset
def test_two_workers_started_together_on_a_fresh_sqlite_file_both_run(env_kwargs, tmp_path):
    if env_kwargs:
        pytest.skip("the search trains on the shipped gait")
    _run_two_workers_at_once(f"sqlite:///{tmp_path / 'search.db'}", tmp_path)


def _postgres_program(name: str) -> str | None:
    found = shutil.which(name) or sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return found if isinstance(found, str) else (found[-1] if found else None)


def _free_local_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _run_server_program(command: list[str], cwd: pathlib.Path) -> None:
    """Run initdb or pg_ctl from ``cwd`` (the server's user may not enter the test's own directory)."""
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=120, cwd=cwd)
    assert done.returncode == 0, f"{' '.join(command)} failed:\n{done.stdout}{done.stderr}"


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A PostgreSQL server of its own on a free loopback port, in a temporary directory, for
    the test's duration: ``postgresql://postgres@127.0.0.1:PORT/postgres`` (a fresh database).
    PostgreSQL refuses to run as root, so as root its programs run as the user ``nobody``."""
    pytest.importorskip("psycopg2", reason='no PostgreSQL driver: pip install "asym-biped[postgres]"')
    initdb, pg_ctl = _postgres_program("initdb"), _postgres_program("pg_ctl")
    if initdb is None or pg_ctl is None:
        pytest.skip("PostgreSQL is not installed (no initdb and pg_ctl on PATH or in /usr/lib/postgresql/*/bin)")
    as_server_user: list[str] = []
    base = pathlib.Path(tempfile.mkdtemp(prefix="asym-biped-postgres-"))  # pytest's tmp_path is private to root
    if os.geteuid() == 0:
        runuser = shutil.which("runuser")
        if runuser is None:
            pytest.skip("PostgreSQL refuses to run as root, and runuser (to run it as nobody) is not installed")
        as_server_user = [runuser, "-u", "nobody", "--"]
        os.chown(base, 65534, 65534)
    data, port = base / "data", _free_local_port()
    try:
        _run_server_program([*as_server_user, initdb, "-D", str(data), "-U", "postgres", "-A", "trust", "--no-sync"],
                            base)
        _run_server_program([*as_server_user, pg_ctl, "-D", str(data), "-l", str(base / "server.log"), "-w", "-t",
                             "60", "-o", f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off", "start"],
                            base)
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        if (data / "postmaster.pid").exists():
            subprocess.run([*as_server_user, pg_ctl, "-D", str(data), "-m", "immediate", "-w", "stop"],
                           check=False, capture_output=True, timeout=60, cwd=base)
        shutil.rmtree(base, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.ci_subset
def test_two_workers_started_together_on_a_fresh_postgres_database_both_run(env_kwargs, postgres_url, tmp_path):
    if env_kwargs:
        pytest.skip("the search trains on the shipped gait")
    _run_two_workers_at_once(postgres_url, tmp_path)
