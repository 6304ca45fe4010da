"""Tests of the compiled model layer (``model/kernels.py``) against independent references.

* **The numpy implementation it replaced.** ``tests/data/model_reference.npz`` holds every
  public output of :class:`BipedModel` at seeded states, computed by the numpy / plain-float
  implementation of commit 108ea64 (numpy batch code, ``np.linalg.solve`` for Eq. 5) with
  :func:`public_outputs` below (``python tests/test_model_compiled.py OUT.npz`` with that
  checkout first on ``PYTHONPATH`` writes it again).
* **The same source, interpreted.** A subprocess with ``NUMBA_DISABLE_JIT=1`` runs the kernels
  as plain Python: D, H, the impact and the kinematics must agree with the compiled results.
* **Batched equals looped**, bitwise, for a mixed-stance batch (one kernel call).
* **The numpy fallback** (stale ``_generated.py``) gives the same numbers and warns.
* **numba's cache** serves every kernel to a second process without compiling (``cache=True``
  works: no "Cannot cache" warning, no cache miss).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from asym_biped_env.model import BipedModel, Stance, kernels, kinematics
from asym_biped_env.model.biped import KernelConstants
from asym_biped_env.params import BipedParams

REFERENCE = pathlib.Path(__file__).parent / "data" / "model_reference.npz"
ROOT = pathlib.Path(__file__).resolve().parents[1]
DISTINCT = BipedParams(L1=0.31, L2=0.27, L3=0.07, L4=0.25, L5=0.22, W=0.17,
                       m1=0.9, m2=1.3, m3=4.1, m4=1.1, m5=0.7, g=9.7)
PARAMS = {"fig1": BipedParams(), "distinct": DISTINCT}
X1_MINUS_Q = np.array([-0.333, -0.027, 0.360, -0.293, 0.064, 0.038, -0.506, 0.212])
X1_MINUS_DQ = np.array([-1.184, -0.477, 0.099, 0.278, -0.100, 0.099, 1.398, 0.0])
X2_MINUS_Q = np.array([-0.365, 0.041, 0.229, -0.391, -0.055, -0.009, -0.881, 0.167])
X2_MINUS_DQ = np.array([-0.420, 0.487, -1.941, -1.128, 0.861, 0.407, -2.477, -1.674])
# Measured against the reference, relative to each output's largest entry (or 1): the
# kinematics, energy and GRF agree bitwise; D, H to 2.1e-16; ddq to 2.8e-13; q+ and the
# heading to 1.4e-17; the velocities and impulse of Eq. 5 to 1.8e-12 (robot by robot). The
# last is the conditioning of the KKT system (cond 3e4 .. 3e5): D_e summed in another order
# (1e-16) and LU here against LAPACK's move the solution by cond x eps, and the reference
# itself is 6e-12 from the exact (40-digit) solution. Hence two tolerances.
RTOL = 1e-12
RTOL_KKT = 1e-11  # dq+, impulse, trailing-foot velocity, dq_e+ of Eq. 5
KKT_FIELDS = {"impact/1", "impact/2", "impact/4", "impact/6"}


def seeded_inputs(seed: int = 2026, n: int = 10) -> dict:
    """n states (the paper's x1-, x2- first), torques, accelerations, alternating stances."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.6, 0.6, size=(n, 8))
    dq = rng.normal(size=(n, 8))
    q[0], dq[0], q[1], dq[1] = X1_MINUS_Q, X1_MINUS_DQ, X2_MINUS_Q, X2_MINUS_DQ
    u = rng.normal(size=(n, 6))
    ddq = rng.normal(size=(n, 8))
    return {"q": q, "dq": dq, "u": u, "ddq": ddq, "stance": np.array([1, 2] * (n // 2))}


def public_outputs(model: BipedModel, x: dict) -> dict:
    """Every public output of the model at the inputs ``x``: {"method/field": array}."""
    q, dq, u, ddq, s = x["q"], x["dq"], x["u"], x["ddq"], x["stance"]
    calls = {
        "mass_matrix": model.mass_matrix(q, s),
        "dynamics": model.dynamics(q, dq, s),
        "gravity_forces": model.gravity_forces(q, s),
        "accelerations": model.accelerations(q, dq, u, s),
        "energy": model.energy(q, dq, s),
        "ground_reaction_force": model.ground_reaction_force(q, dq, ddq, s),
        "mass_positions": model.mass_positions(q, s),
        "mass_jacobians": model.mass_jacobians(q, s),
        "swing_foot_position": model.swing_foot_position(q, s),
        "swing_foot_jacobian": model.swing_foot_jacobian(q, s),
        "swing_foot_velocity": model.swing_foot_velocity(q, dq, s),
        "swing_foot_acceleration_bias": model.swing_foot_acceleration_bias(q, dq, s),
        "com_position": model.com_position(q, s),
        "com_jacobian": model.com_jacobian(q, s),
        "skeleton": model.skeleton(q, s),
        "relabel": model.relabel(q, s),
        "impact": model.impact(q, dq, s),
    }
    flat = {}
    for name, value in calls.items():
        for i, v in enumerate(value if isinstance(value, tuple) else (value,)):
            flat[f"{name}/{i}"] = np.asarray(v)
    return flat


def reference(params_id: str):
    data = np.load(REFERENCE)
    x = {k: data[f"{params_id}/input/{k}"] for k in ("q", "dq", "u", "ddq", "stance")}
    ref = {k[len(params_id) + 1:]: data[k] for k in data.files
           if k.startswith(params_id + "/") and "/input/" not in k}
    return x, ref


def assert_close(actual, expected, label, rtol=None):
    """max |actual - expected| <= rtol max(max |expected|, 1): relative to the output's scale
    (``rtol`` by default :data:`RTOL`, :data:`RTOL_KKT` for the KKT fields of the impact)."""
    if rtol is None:
        rtol = RTOL_KKT if label.split(" ")[0] in KKT_FIELDS else RTOL
    assert actual.shape == expected.shape, (label, actual.shape, expected.shape)
    scale = max(float(np.max(np.abs(expected), initial=0.0)), 1.0)
    err = float(np.max(np.abs(actual - expected), initial=0.0))
    assert err <= rtol * scale, f"{label}: max error {err:.3e} (scale {scale:.3g})"


# ====================================================== 1. the replaced implementation
@pytest.mark.parametrize("params_id", list(PARAMS))
def test_batch_matches_the_numpy_implementation(params_id):
    x, ref = reference(params_id)
    out = public_outputs(BipedModel(PARAMS[params_id]), x)
    assert set(out) == set(ref)
    for key, value in out.items():
        assert_close(value, ref[key], key)


@pytest.mark.parametrize("params_id", list(PARAMS))
def test_one_robot_matches_the_numpy_implementation(params_id):
    x, ref = reference(params_id)
    model = BipedModel(PARAMS[params_id])
    for n in range(len(x["q"])):
        out = public_outputs(model, {k: v[n] for k, v in x.items()})
        for key, value in out.items():
            assert_close(value, ref[key][n], f"{key} robot {n}")


# ======================================================= 2. batched == looped, bitwise
def test_mixed_batch_equals_looped_single_bitwise():
    x, _ = reference("distinct")
    model = BipedModel(DISTINCT)
    batched = public_outputs(model, x)
    pos, jac = model.points_and_jacobians(x["q"], x["stance"])
    batched["points/0"], batched["points/1"] = pos, jac
    for n in range(len(x["q"])):
        one = public_outputs(model, {k: v[n] for k, v in x.items()})
        one["points/0"], one["points/1"] = model.points_and_jacobians(x["q"][n], int(x["stance"][n]))
        for key, value in one.items():
            np.testing.assert_array_equal(value, batched[key][n], err_msg=f"{key} robot {n}")


def test_mixed_batch_is_one_kernel_call(monkeypatch):
    """A mixed-stance batch runs the batch kernel once, with the per-robot phases."""
    calls = []
    original = kernels.dynamics_batch

    def spy(first, last, q, dq, k_table, phase, D, H):
        calls.append(phase.copy())
        return original(first, last, q, dq, k_table, phase, D, H)

    monkeypatch.setattr(kernels, "dynamics_batch", spy)
    stance = np.array([1, 2, 2, 1, 2])
    BipedModel().dynamics(np.zeros((5, 8)), np.zeros((5, 8)), stance)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0], stance - 1)


def test_points_and_jacobians_agree_with_the_named_methods():
    x, _ = reference("fig1")
    model = BipedModel()
    q, s = x["q"].reshape(2, 5, 8), x["stance"].reshape(2, 5)
    pos, jac = model.points_and_jacobians(q, s)
    assert pos.shape == (2, 5, 6, 3) and jac.shape == (2, 5, 6, 3, 8)
    np.testing.assert_array_equal(pos[..., :5, :], model.mass_positions(q, s))
    np.testing.assert_array_equal(pos[..., 5, :], model.swing_foot_position(q, s))
    np.testing.assert_array_equal(jac[..., :5, :, :], model.mass_jacobians(q, s))
    np.testing.assert_array_equal(jac[..., 5, :, :], model.swing_foot_jacobian(q, s))


def test_inputs_of_any_layout_give_the_same_numbers():
    """Lists, ints, Fortran order, strided views and read-only arrays are copied into the one
    array type the kernels are compiled for: same numbers, no new compilation."""
    model = BipedModel()
    x, _ = reference("fig1")
    q, dq = x["q"][:4], x["dq"][:4]
    D, H = model.dynamics(q, dq, 2)
    n_signatures = len(getattr(kernels.dynamics_batch, "signatures", ()))
    frozen = q.copy()
    frozen.setflags(write=False)
    wide = np.zeros((4, 16))
    wide[:, ::2] = q
    for variant in (q.tolist(), np.asfortranarray(q), wide[:, ::2], frozen):
        D2, H2 = model.dynamics(variant, dq, 2)
        np.testing.assert_array_equal(D2, D)
        np.testing.assert_array_equal(H2, H)
    np.testing.assert_array_equal(model.mass_matrix(np.zeros(8, dtype=int), 1), model.mass_matrix(np.zeros(8), 1))
    assert len(getattr(kernels.dynamics_batch, "signatures", ())) == n_signatures


def test_empty_and_single_robot_batches_keep_their_shapes():
    model = BipedModel()
    empty, one = np.zeros((0, 8)), np.full((1, 8), 0.1)
    for stance in (1, np.zeros(0, dtype=int)):
        D, H = model.dynamics(empty, empty, stance)
        res = model.impact(empty, empty, stance)
        assert D.shape == (0, 8, 8) and H.shape == (0, 8) and res.dq_extended_plus.shape == (0, 12)
        assert model.points_and_jacobians(empty, stance)[1].shape == (0, 6, 3, 8)
    res = model.impact(one, one, np.array([2]))
    assert res.dq_plus.shape == (1, 8) and res.heading.shape == (1,)
    np.testing.assert_array_equal(res.dq_plus[0], model.impact(one[0], one[0], 2).dq_plus)


# ====================================================================== 3. bad input
@pytest.mark.parametrize("bad_q, message", [
    (np.zeros(7), r"q must have shape \(8,\) or \(\.\.\., 8\); found \(7,\)"),
    (np.zeros((3, 9)), r"found \(3, 9\)"),
    (1.0, r"found \(\)"),
])
def test_bad_q_shapes_raise(bad_q, message):
    model = BipedModel()
    for call in (lambda: model.points_and_jacobians(bad_q, 1), lambda: model.mass_matrix(bad_q, 1),
                 lambda: model.impact(bad_q, bad_q, 1), lambda: model.relabel(bad_q, 1)):
        with pytest.raises(ValueError, match=message):
            call()


def test_bad_dq_u_ddq_shapes_raise():
    model = BipedModel()
    q = np.zeros((3, 8))
    with pytest.raises(ValueError, match=r"dq must have the shape of q \(3, 8\), found \(2, 8\)"):
        model.dynamics(q, np.zeros((2, 8)), 1)
    with pytest.raises(ValueError, match=r"dq must have the shape of q \(3, 8\), found \(8,\)"):
        model.impact(q, np.zeros(8), 1)
    with pytest.raises(ValueError, match=r"u must have shape \(6,\)"):
        model.accelerations(q, q, np.zeros((3, 5)), 1)
    with pytest.raises(ValueError, match=r"ddq must have shape \(8,\)"):
        model.ground_reaction_force(q, q, np.zeros((3, 7)), 1)


@pytest.mark.parametrize("bad", [0, 3, -1, 1.5 + 1j, "x", None, np.array([1, 0, 2]), np.array([[1, 2, 1]])],
                         ids=["0", "3", "-1", "complex", "str", "None", "array-with-0", "wrong-shape"])
def test_bad_stance_raises(bad):
    model = BipedModel()
    q = np.zeros((3, 8))
    for call in (lambda: model.dynamics(q, q, bad), lambda: model.impact(q, q, bad),
                 lambda: model.points_and_jacobians(q, bad), lambda: model.skeleton(q, bad)):
        with pytest.raises(ValueError, match="stance"):
            call()
    with pytest.raises(ValueError, match="stance"):
        model.kernel_constants(bad)


# ============================================================ 4. the one-robot kernels
def test_kernel_constants_drive_the_kernels():
    """``kernel_constants`` are what the compiled kernels take: impact_one and dynamics_one
    with them reproduce the model (the interface the hybrid kernels use)."""
    model = BipedModel(DISTINCT)
    p = DISTINCT
    masses = {Stance.LEFT: np.array([p.m1, p.m2, p.m3, p.m4, p.m5]),
              Stance.RIGHT: np.array([p.m5, p.m4, p.m3, p.m2, p.m1])}  # chain order: stance leg first
    x, _ = reference("distinct")
    for stance in (Stance.LEFT, Stance.RIGHT):
        kc = model.kernel_constants(stance)
        np.testing.assert_array_equal(kc.sqrt_masses, np.sqrt(masses[stance]))
        np.testing.assert_array_equal(kc.masses, masses[stance])
        assert isinstance(kc, KernelConstants) and kc._fields == ("mass_rows", "points", "sqrt_masses", "masses")
        q, dq = x["q"][3], x["dq"][3]
        D, H = np.empty((8, 8)), np.empty(8)
        kernels.dynamics_one(q, dq, kc.mass_rows, D, H)
        D_ref, H_ref = model.dynamics(q, dq, stance)
        np.testing.assert_array_equal(D, D_ref)
        np.testing.assert_array_equal(H, H_ref)
        q_plus, dq_plus, impulse, dq_e = np.empty(8), np.empty(8), np.empty(4), np.empty(12)
        heading = kernels.impact_one(q, dq, kc.points, masses[stance], q_plus, dq_plus, impulse, dq_e)
        res = model.impact(q, dq, stance)
        for value, field in ((q_plus, res.q_plus), (dq_plus, res.dq_plus), (impulse, res.impulse),
                             (dq_e, res.dq_extended_plus), (heading, res.heading)):
            np.testing.assert_array_equal(value, field)


@pytest.mark.parametrize("name", list(kinematics.SHAPES))
def test_single_runs_the_compiled_generated_function(name):
    """``kinematics.Single`` (one robot, one phase) against the numpy batch code it was traced
    from: bitwise the same."""
    p = DISTINCT
    single = kinematics.Single(name, (p.L1, p.L2, p.W, p.L3, p.L4, p.L5), (p.m1, p.m2, p.m3, p.m4, p.m5), p.g)
    rng = np.random.default_rng(31)
    q, dq = rng.uniform(-0.6, 0.6, 8), rng.normal(size=8)
    out = single(q.tolist(), dq.tolist() if single.with_dq else None)
    ref = kinematics.batch(name, q[None], dq[None] if single.with_dq else None, single.K)
    np.testing.assert_array_equal(out, np.concatenate([r.reshape(-1) for r in ref]))


def test_lu_solve_with_partial_pivoting():
    rng = np.random.default_rng(5)
    for n in (2, 4, 16):
        A = rng.normal(size=(n, n))
        A[0, 0] = 0.0  # needs a row exchange
        b = rng.normal(size=n)
        x = b.copy()
        kernels.solve_in_place(A.copy(), x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    singular = np.ones((3, 3))
    x = np.ones(3)
    with np.errstate(all="ignore"):
        kernels.solve_in_place(singular, x)  # a failure is data: inf / nan, no exception
    assert not np.all(np.isfinite(x))


# ========================================================= 5. the numpy fallback
def test_numpy_fallback_gives_the_same_numbers():
    x, ref = reference("distinct")
    model = BipedModel(DISTINCT)
    model._kernels = kernels.NumpyKernels(model._tables)
    out = public_outputs(model, x)
    for key, value in out.items():
        assert_close(value, ref[key], key)
    single = public_outputs(model, {k: v[1] for k, v in x.items()})
    for key, value in single.items():
        assert_close(value, ref[key][1], key)


def _run(code: str, env_extra: dict | None = None, args=()) -> subprocess.CompletedProcess:
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, *args, "-c", textwrap.dedent(code)], cwd=ROOT, env=env,
                          check=False, capture_output=True, text=True, timeout=600)


def test_stale_generated_code_warns_and_falls_back(tmp_path):
    code = f"""
        import sys, types, warnings
        import numpy as np
        stale = types.ModuleType("asym_biped_env.model._generated")  # traced from another algorithm
        stale.FINGERPRINT = "stale"
        sys.modules[stale.__name__] = stale
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            from asym_biped_env.model import BipedModel, kernels
        assert any("out of date" in str(w.message) for w in caught), [str(w.message) for w in caught]
        assert not kernels.AVAILABLE
        model = BipedModel()
        assert type(model._kernels).__name__ == "NumpyKernels"
        q, dq = np.full((3, 8), 0.1), np.full((3, 8), -0.3)
        D, H = model.dynamics(q, dq, np.array([1, 2, 1]))
        res = model.impact(q[1], dq[1], 2)
        np.savez({str(tmp_path / "stale.npz")!r}, D=D, H=H, dq_plus=res.dq_plus)
    """
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    stale = np.load(tmp_path / "stale.npz")
    model = BipedModel()
    q, dq = np.full((3, 8), 0.1), np.full((3, 8), -0.3)
    D, H = model.dynamics(q, dq, np.array([1, 2, 1]))
    assert_close(stale["D"], D, "D")
    assert_close(stale["H"], H, "H")
    assert_close(stale["dq_plus"], model.impact(q[1], dq[1], 2).dq_plus, "dq_plus")


# ====================================================== 6. interpreted == compiled
def kernel_figures(model: BipedModel, q, dq, stance) -> dict:
    """D, H, kinematics and the impact of a mixed batch, and of single robots."""
    D, H = model.dynamics(q, dq, stance)
    positions, jacobians = model.points_and_jacobians(q, stance)
    res = model.impact(q, dq, stance)
    return {"D": D, "H": H, "positions": positions, "jacobians": jacobians,
            "skeleton": model.skeleton(q, stance), "bias": model.swing_foot_acceleration_bias(q, dq, stance),
            "q_plus": res.q_plus, "dq_plus": res.dq_plus, "impulse": res.impulse,
            "dq_e": res.dq_extended_plus, "heading": res.heading,
            "one_dq_plus": model.impact(q[1], dq[1], int(stance[1])).dq_plus,
            "one_D": model.dynamics(q[2], dq[2], int(stance[2]))[0]}


FIGURE_PARAMS = {"fig1": BipedParams(), "symmetric": BipedParams.symmetric()}
INTERPRETED = """
    import json, sys
    import numpy as np
    sys.path.insert(0, "tests")
    from asym_biped_env._jit import JIT_ENABLED
    from asym_biped_env.model import BipedModel
    from test_model_compiled import FIGURE_PARAMS, kernel_figures
    assert not JIT_ENABLED
    rng = np.random.default_rng(77)
    q, dq, stance = rng.uniform(-0.5, 0.5, (4, 8)), rng.normal(size=(4, 8)), np.array([1, 2, 2, 1])
    out = {name: {k: np.asarray(v).tolist() for k, v in kernel_figures(BipedModel(p), q, dq, stance).items()}
           for name, p in FIGURE_PARAMS.items()}
    json.dump({"q": q.tolist(), "dq": dq.tolist(), "stance": stance.tolist(), "out": out}, sys.stdout)
"""


def test_interpreted_kernels_agree_with_compiled():
    """``NUMBA_DISABLE_JIT=1`` runs the same kernels as Python: the same numbers (measured:
    bitwise the same on this machine)."""
    proc = _run(INTERPRETED, {"NUMBA_DISABLE_JIT": "1"})
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    q, dq, stance = np.array(data["q"]), np.array(data["dq"]), np.array(data["stance"])
    for name, params in FIGURE_PARAMS.items():
        interpreted = data["out"][name]
        for key, value in kernel_figures(BipedModel(params), q, dq, stance).items():
            assert_close(np.array(interpreted[key]), np.asarray(value), f"{name} {key}")


# ============================================================== 7. numba's disk cache
WARM = """
    import json, sys
    import numpy as np
    from asym_biped_env.model import BipedModel, kernels
    from asym_biped_env.model.kinematics import GENERATED
    model = BipedModel()
    q, dq = np.full((3, 8), 0.1), np.full((3, 8), 0.2)
    stance = np.array([1, 2, 1])
    for qq, dd, s in ((q, dq, stance), (q[0], dq[0], 1)):
        model.dynamics(qq, dd, s), model.mass_matrix(qq, s), model.points_and_jacobians(qq, s)
        model.swing_foot_acceleration_bias(qq, dd, s), model.skeleton(qq, s), model.relabel(qq, s)
        model.impact(qq, dd, s)
    from asym_biped_env._jit import ENTRY_KERNELS
    dispatchers = {f"kernels.{n}": d for n, d in vars(kernels).items() if hasattr(d, "stats")}
    dispatchers.update({f"_generated.{n}": d for n, d in vars(GENERATED).items() if hasattr(d, "stats")})
    dispatchers.update({k.name: k.dispatcher for k in ENTRY_KERNELS})
    stats = {n: [sum(d.stats.cache_hits.values()), sum(d.stats.cache_misses.values())]
             for n, d in dispatchers.items() if d.signatures}
    json.dump(stats, sys.stdout)
"""


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"), reason="needs the JIT")
def test_every_kernel_loads_from_the_disk_cache():
    """A second process compiles nothing: each kernel used is a cache hit (``cache=True``
    works for every kernel; a "Cannot cache" NumbaWarning would be an error here)."""
    args = ("-W", "error::numba.core.errors.NumbaWarning")
    first = _run(WARM, args=args)  # fills the cache if this is the first run on the machine
    assert first.returncode == 0, first.stderr
    second = _run(WARM, args=args)
    assert second.returncode == 0, second.stderr
    stats = json.loads(second.stdout)
    # the entry kernels load from the cache; the kernels they call are inside them, never loaded
    assert "kernels.impact_batch" in stats and "model.kernels.dynamics_batch" in stats, sorted(stats)
    assert "_generated.points_jacobians" not in stats, sorted(stats)
    misses = {name: s for name, s in stats.items() if s[1] or not s[0]}
    assert not misses, f"compiled instead of loaded from the cache (hits, misses): {misses}"


if __name__ == "__main__":  # write the reference with the implementation on the path
    data = {}
    for pid, params in PARAMS.items():
        x = seeded_inputs()
        data.update({f"{pid}/input/{k}": v for k, v in x.items()})
        data.update({f"{pid}/{k}": v for k, v in public_outputs(BipedModel(params), x).items()})
    np.savez_compressed(sys.argv[1], **data)


def test_run_batch_covers_every_robot_once_and_small_batches_stay_on_the_calling_thread():
    """run_batch splits robots 0..n-1 into ranges that cover each robot exactly once; below
    SERIAL_BATCH robots it runs one range on the calling thread, above it several threads
    take ranges; and the numbers of a small and a large batch agree bitwise."""
    import threading
    import time

    from asym_biped_env._jit import JIT_ENABLED, SERIAL_BATCH, batch_thread_count, run_batch

    calls: list[tuple[int, int, int]] = []

    def record(first, last, out):
        calls.append((int(first), int(last), threading.get_ident()))
        out[first:last] += 1
        time.sleep(0.01)  # a range takes a while, as a kernel's does: every thread gets some

    for n in (1, SERIAL_BATCH - 1, SERIAL_BATCH, 5 * SERIAL_BATCH + 3):
        calls.clear()
        out = np.zeros(n, dtype=np.int64)
        run_batch(record, n, out)
        np.testing.assert_array_equal(out, 1)
        if n < SERIAL_BATCH or not JIT_ENABLED or batch_thread_count() == 1:
            assert calls == [(0, n, threading.get_ident())]
        else:
            assert len(calls) > 1 and len({ident for _, _, ident in calls}) > 1, calls
    model = BipedModel()
    q = np.random.default_rng(3).uniform(-0.5, 0.5, (SERIAL_BATCH + 5, 8))
    small, large = model.points_and_jacobians(q[:3], 1), model.points_and_jacobians(q, 1)
    for a, b in zip(small, large):
        np.testing.assert_array_equal(a, b[:3])
