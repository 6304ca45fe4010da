"""The kernels compile once per machine: every entry kernel has one signature, the first use
compiles them all in worker processes, and a later process compiles nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from asym_biped_env import _compile, _jit

ROOT = Path(__file__).resolve().parents[1]
NEEDS_JIT = pytest.mark.skipif(not _jit.JIT_ENABLED, reason="needs the JIT")


def _kernel(name: str, cost: float) -> _jit.EntryKernel:
    return _jit.EntryKernel(name, None, None, cost)


def test_shares_give_every_kernel_to_one_worker_the_largest_first():
    kernels = [_kernel(n, c) for n, c in (("a", 1.0), ("b", 80.0), ("c", 80.0), ("d", 6.0), ("e", 10.0))]
    shares = _compile.shares(kernels, 2)
    names = sorted(k.name for share in shares for k in share)
    assert names == ["a", "b", "c", "d", "e"]
    assert [share[0].name for share in shares] == ["b", "c"]  # the two largest, one each
    loads = [sum(k.cost for k in share) for share in shares]
    assert max(loads) - min(loads) <= 10.0
    assert _compile.shares(kernels, 1) == [sorted(kernels, key=lambda k: -k.cost)]


@NEEDS_JIT
def test_every_entry_kernel_declares_its_one_signature():
    for module in _compile.KERNEL_MODULES:
        __import__(module)
    names = [k.name for k in _jit.ENTRY_KERNELS]
    assert len(set(names)) == len(names), names
    assert {"model.kernels.impact_batch", "model.kernels.dynamics_batch", "hybrid.step.step_hzd",
            "hybrid.step.step_full"} <= set(names)  # one step kernel per mode
    assert all(k.signature is not None and k.cost > 0 for k in _jit.ENTRY_KERNELS)


@NEEDS_JIT
def test_an_entry_kernel_refuses_other_argument_types_instead_of_compiling_again():
    from asym_biped_env.model import BipedModel, kernels

    model = BipedModel()
    model.dynamics(np.zeros((2, 8)), np.zeros((2, 8)), 1)  # loads the kernels
    before = list(kernels.dynamics_batch.signatures)
    q = np.zeros((2, 8), dtype=np.float32)
    with pytest.raises(TypeError):
        kernels.dynamics_batch(0, 2, q, q, model._tables.mass_rows, np.ones(2, dtype=np.int64),
                               np.empty((2, 8, 8)), np.empty((2, 8)))
    assert kernels.dynamics_batch.signatures == before


# A later process: one walking step in each mode, a vector env, and the model's calls; it
# prints the number of the package's kernels numba compiled in it.
LATER_PROCESS = """
    import numpy as np, gymnasium as gym
    from numba.core import event
    compiled = []
    class Count(event.Listener):
        def on_start(self, ev):
            f = getattr(ev.data.get("dispatcher"), "py_func", None)
            if f is not None and f.__module__.startswith("asym_biped_env"):
                compiled.append(f.__qualname__)
        def on_end(self, ev):
            pass
    event.register("numba:compile", Count())
    import asym_biped_env
    for mode in ("hzd", "full"):
        env = gym.make("AsymBiped-v0", mode=mode)
        env.reset(seed=0)
        env.step(np.zeros(6, dtype=np.float32))
    vec = gym.make_vec("AsymBiped-v0", num_envs=70)
    vec.reset(seed=0)
    vec.step(np.zeros((70, 6), dtype=np.float32))
    model = asym_biped_env.BipedModel()
    q = np.full((3, 8), 0.1)
    model.dynamics(q, q, 1), model.mass_matrix(q, 1), model.skeleton(q, 1), model.relabel(q, 1)
    model.swing_foot_acceleration_bias(q, q, 1), model.impact(q, q, 1)
    print("COMPILED", compiled)
"""


@NEEDS_JIT
@pytest.mark.slow
@pytest.mark.ci_subset
def test_a_later_process_compiles_nothing(tmp_path):
    """After the first use (here: this test's own first process, or an earlier one on this
    machine) a process that steps both modes, a vector env and the model compiles no kernel."""

    def run() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", textwrap.dedent(LATER_PROCESS)], cwd=ROOT, env=dict(os.environ),
                              capture_output=True, text=True, timeout=1200, check=False)

    first = run()
    assert first.returncode == 0, first.stderr
    second = run()
    assert second.returncode == 0, second.stderr
    assert "COMPILED []" in second.stdout, second.stdout
    assert (_jit.cache_directory() / "complete").exists()  # the first use finished
