"""The compiled simulation core against the same source run as plain Python, and batches
against single robots.

* ``NUMBA_DISABLE_JIT=1`` runs every kernel interpreted (in a subprocess): a few walking
  steps of each mode must agree with the compiled ones to 1e-12;
* a batch of robots with different perturbations and beta (each with its own adaptive step)
  gives every robot what it gets alone;
* a robot that fails inside a batch leaves the others unchanged.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from asym_biped_env.gait import gait_from_reference_orbit
from asym_biped_env.hybrid import systems
from asym_biped_env.hybrid.step import StepOptions, simulate_step, simulate_steps
from asym_biped_env.model import Stance

ORBIT_PATH = pathlib.Path(__file__).resolve().parent / "data" / "reference_orbit.json"
OPTIONS = StepOptions(friction_coefficient=0.7)  # the reference orbit's peak friction ratio is 0.603
FIGURES = ("step_time", "max_friction_ratio", "min_normal_force", "min_clearance", "mid_clearance",
           "min_lateral_gap", "min_dtheta", "peak_torque", "effort", "min_decoupling_sigma", "step_length")

# Two steps of each mode from perturbed post-impact states, as a script (so that it can run
# in a fresh interpreter with the JIT disabled). Full order at eps = 0.05 s: the default 0.02 s
# (K_P / eps^2 = 2500) amplifies the interpreter's other rounding to 2e-10 in the contact forces.
SCRIPT = """
import json, sys
import numpy as np
from dataclasses import replace

from asym_biped_env.gait import gait_from_reference_orbit
from asym_biped_env.hybrid.step import StepOptions, simulate_step
from asym_biped_env.model import Stance
from asym_biped_env.motion import MotionGains
gait = gait_from_reference_orbit(sys.argv[1])
model = gait.model
out = []
for mode, stance, dq_shift, beta in (("hzd", 1, 0.02, 0.0), ("hzd", 2, -0.03, 0.01), ("full", 1, 0.02, 0.0),
                                     ("full", 2, 0.0, -0.01)):
    stance = Stance(stance)
    imp = model.impact(gait.q_minus[stance.other], gait.dq_minus[stance.other], stance.other)
    dq = imp.dq_plus + dq_shift
    r = simulate_step(model, gait.phase(stance), imp.q_plus, dq, beta=np.full(6, beta), mode=mode,
                      options=StepOptions(friction_coefficient=0.7, gains=MotionGains(epsilon=0.05)))
    out.append({"failure": r.failure, "q_minus": r.q_minus.tolist(), "dq_minus": r.dq_minus.tolist(),
                "rhs": r.rhs_evaluations, **{k: float(getattr(r, k)) for k in %r}})
print(json.dumps(out))
""" % (FIGURES,)  # noqa: UP031 - a script full of braces: str.format would double each of them


@pytest.fixture(scope="module")
def gait():
    return gait_from_reference_orbit(ORBIT_PATH)


def _run_script(env_extra: dict) -> list:
    env = {**os.environ, **env_extra}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(ORBIT_PATH)], capture_output=True, text=True, env=env,
                          timeout=1200, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.ci_subset
def test_interpreted_and_compiled_steps_agree():
    compiled = _run_script({})
    interpreted = _run_script({"NUMBA_DISABLE_JIT": "1"})
    for c, i in zip(compiled, interpreted):
        assert c["failure"] is None and i["failure"] is None
        assert c["rhs"] == i["rhs"]  # the same accepted and rejected steps
        np.testing.assert_allclose(c["q_minus"], i["q_minus"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(c["dq_minus"], i["dq_minus"], rtol=0, atol=1e-12)
        for key in FIGURES:
            assert abs(c[key] - i[key]) <= 1e-12 * max(1.0, abs(c[key])), key


@pytest.mark.parametrize("mode", ["hzd", "full"])
def test_a_batch_gives_every_robot_its_own_step(gait, mode):
    model = gait.model
    imp = model.impact(gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT], Stance.RIGHT)
    rng = np.random.default_rng(3)
    n = 5
    dq = imp.dq_plus + rng.normal(scale=0.005, size=(n, 8))
    beta = rng.normal(scale=0.005, size=(n, 6))
    options = StepOptions(friction_coefficient=2.0)  # valid steps: their figures are continuous
    batch = simulate_steps(model, gait.phase(Stance.LEFT), np.tile(imp.q_plus, (n, 1)), dq, beta, mode, options)
    assert batch.failure == [None] * n
    for k in range(n):
        one = simulate_step(model, gait.phase(Stance.LEFT), imp.q_plus, dq[k], beta[k], mode, options)
        assert batch.rhs_evaluations[k] == one.rhs_evaluations  # the robot's own step sizes
        # Nothing is shared, and h_c is fitted inside each robot's kernel: bitwise equal.
        np.testing.assert_array_equal(batch.q_minus[k], one.q_minus)
        for key in FIGURES:
            assert getattr(batch, key)[k] == getattr(one, key), key


def test_a_failing_robot_leaves_the_others_unchanged(gait):
    model = gait.model
    imp = model.impact(gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT], Stance.RIGHT)
    q = np.tile(imp.q_plus, (3, 1))
    dq = np.tile(imp.dq_plus, (3, 1))
    dq[1, 0] += 3.0  # theta runs backwards: fails at once
    q[2, 3] = np.nan  # not even a state
    r = simulate_steps(model, gait.phase(Stance.LEFT), q, dq, options=OPTIONS)
    assert r.failure[0] is None and r.failure[1] == "theta reversal" and r.failure[2] == "solver failure"
    alone = simulate_step(model, gait.phase(Stance.LEFT), imp.q_plus, imp.dq_plus, options=OPTIONS)
    np.testing.assert_array_equal(r.q_minus[0], alone.q_minus)
    assert r.rhs_evaluations[0] == alone.rhs_evaluations
    assert np.all(np.isnan(r.q_minus[1:])) and np.all(np.isnan(r.z[1:]))
    np.testing.assert_array_equal(r.impact.q_plus[0], alone.impact.q_plus)


def test_one_model_per_robot_matches_each_model_alone(gait):
    from asym_biped_env.model import BipedModel
    models = [gait.model, BipedModel(replace(gait.params, m3=gait.params.m3 * 1.05))]
    imp = models[0].impact(gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT], Stance.RIGHT)
    q, dq = np.tile(imp.q_plus, (2, 1)), np.tile(imp.dq_plus, (2, 1))
    r = simulate_steps(models, gait.phase(Stance.LEFT), q, dq, options=OPTIONS)
    for k, m in enumerate(models):
        one = simulate_step(m, gait.phase(Stance.LEFT), imp.q_plus, imp.dq_plus, options=OPTIONS)
        np.testing.assert_array_equal(r.q_minus[k], one.q_minus)
        np.testing.assert_array_equal(r.impact.dq_plus[k], one.impact.dq_plus)
    assert not np.allclose(r.q_minus[0], r.q_minus[1])  # the heavier torso walks differently
    with pytest.raises(ValueError, match="sequence of 2 BipedModels"):
        simulate_steps(models[:1], gait.phase(Stance.LEFT), q, dq, options=OPTIONS)


@pytest.mark.parametrize("mode", ["hzd", "full"])
def test_the_decoupling_test_decides_as_the_measured_sigma(gait, mode):
    """measure_decoupling=False (the env's setting) tests sigma_min > tolerance without its
    value: the same step, NaN for the figure, and the same failure once the tolerance is above it."""
    imp = gait.model.impact(gait.q_minus[Stance.RIGHT], gait.dq_minus[Stance.RIGHT], Stance.RIGHT)
    phase = gait.phase(Stance.LEFT)

    def step(**kw):
        return simulate_step(gait.model, phase, imp.q_plus, imp.dq_plus, mode=mode, options=replace(OPTIONS, **kw))

    measured, tested = step(), step(measure_decoupling=False)
    assert measured.failure is None and tested.failure is None
    np.testing.assert_array_equal(tested.q_minus, measured.q_minus)
    assert np.isfinite(measured.min_decoupling_sigma) and np.isnan(tested.min_decoupling_sigma)
    tolerance = 1.01 * measured.min_decoupling_sigma
    above = step(decoupling_tolerance=tolerance), step(decoupling_tolerance=tolerance, measure_decoupling=False)
    assert above[0].failure == above[1].failure == "singular decoupling matrix"
    assert above[0].step_time == above[1].step_time


def test_each_robots_work_memory_is_tiled_by_its_views():
    """PhaseParams' work arrays are borrowed views of one row of the kernels' ``work``: in
    order, without gaps or overlaps, ending at N_WORK (R_flat is R's memory, flat, and
    R_controller_flat R_controller's)."""
    work = np.arange(systems.N_WORK, dtype=float)
    z = np.zeros(3)
    p = systems.phase_params(0, z, np.zeros((2, 18)), np.zeros((6, 18)), z, np.zeros((6, 6)), z, np.zeros((6, 1)),
                             z, False, z, np.zeros((6, 6)), False, z, z, z, z, z,
                             np.zeros(len(systems.FUNCTIONS), dtype=np.int64), z, True, work)
    flat = ("R_flat", "R_controller_flat")  # the memory of R and of R_controller, flat
    views = [name for name in systems.PhaseParams._fields[systems.PhaseParams._fields.index("R"):] if name not in flat]
    starts = [int(getattr(p, name).flat[0]) for name in views]
    ends = [int(getattr(p, name).flat[-1]) + 1 for name in views]
    assert starts[0] == 0 and ends[-1] == systems.N_WORK
    assert starts[1:] == ends[:-1]
    np.testing.assert_array_equal(p.R_flat, p.R.ravel())
    np.testing.assert_array_equal(p.R_controller_flat, p.R_controller.ravel())
