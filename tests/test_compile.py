"""The kernels compile once per machine: every entry kernel has one signature, the first use
compiles them all in worker processes, and a later process compiles nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import NamedTuple

import numba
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


def test_the_kernels_of_a_group_compile_in_one_worker():
    """A group's kernels share a large callee, which one worker then compiles once for all."""
    kernels = [_jit.EntryKernel("a", None, None, 5.0, "kinematics"),
               _jit.EntryKernel("b", None, None, 4.0, "kinematics"), _kernel("c", 6.0), _kernel("d", 3.0)]
    shares = _compile.shares(kernels, 2)
    together = next(share for share in shares if any(k.name == "a" for k in share))
    assert {"a", "b"} <= {k.name for k in together}
    assert sorted(sum(k.cost for k in share) for share in shares) == [9.0, 9.0]
    assert all(share == sorted(share, key=lambda k: -k.cost) for share in shares)


@NEEDS_JIT
def test_every_entry_kernel_declares_its_one_signature():
    for module in _compile.KERNEL_MODULES:
        __import__(module)
    names = [k.name for k in _jit.ENTRY_KERNELS]
    assert len(set(names)) == len(names), names
    # one step kernel for both modes; each system's kernels compile on their own (native)
    assert {"model.kernels.impact_batch", "model.kernels.dynamics_batch", "hybrid.step.step_robots",
            "hybrid.systems.zero_dynamics_rhs", "hybrid.systems.full_order_rhs", "hybrid.systems.accept_point",
            "hybrid.systems.guard", "hybrid.systems.evaluated_witnesses",
            "hybrid.systems.configuration"} <= set(names)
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


class _Pair(NamedTuple):
    a: np.ndarray
    k: float


_PAIR = _jit.named_tuple(_Pair, _jit.f8(1), _jit.F8)
_SCALE_SIGNATURE = _jit.signature(_jit.f8(1), _jit.reference(_PAIR), returns=_jit.F8)


@numba.njit(_SCALE_SIGNATURE, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _scale(out, pair):
    """out = k a; returns sum(a) (a native kernel: no Python wrapper)."""
    p = _jit.dereference(pair)
    for i in range(out.size):
        out[i] = p.k * p.a[i]
    return p.a.sum()


_call_scale = _jit.native_caller("test_scale", _SCALE_SIGNATURE)


@numba.njit
def _through_address(address, a, out):
    return _call_scale(address, out, _jit.by_reference(_Pair(a, 3.0)))


@numba.njit
def _with_wrong_types(address, a, out):
    return _call_scale(address, out[:2, 0], _jit.by_reference(_Pair(a, 3.0)))


@NEEDS_JIT
def test_a_native_call_runs_the_kernel_at_its_address_with_the_tuple_by_reference():
    a, out = np.arange(4.0), np.zeros(4)
    assert _through_address(_jit.native_address(_scale), a, out) == 6.0
    np.testing.assert_array_equal(out, 3.0 * a)


@NEEDS_JIT
def test_a_native_call_with_other_argument_types_is_a_typing_error_that_names_them():
    with pytest.raises(numba.core.errors.TypingError, match=r"takes \(int64, array\(float64, 1d, C\)"):
        _with_wrong_types(_jit.native_address(_scale), np.arange(4.0), np.zeros((4, 4)))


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
