"""Records the single-robot straight-line code of the biped's kinematics; writes ``_generated.py``.

Run ``python -m asym_biped_env.model._generate`` after changing the chain table or the
algorithm in ``kinematics.py`` (it takes about a second and needs only numpy).

How: every function of ``kinematics._Chain`` is run once with n = 1 robot on numpy *object*
arrays whose elements are tracer variables (:class:`_Var`). numpy applies each elementwise
operation (``+ - *``, unary ``-``, ``sin``, ``cos``) to the elements in turn, so the tracer
sees exactly the IEEE operations, in exactly the order, that the float batch code performs
for each robot. They are written out as one assignment per operation (dead ones dropped,
exact identities ``x + 0``, ``x * 1``, ``x * 0`` folded): straight-line scalar code that
numba compiles (``asym_biped_env._jit``) into kernels of a fraction of a microsecond, and that
runs as plain Python under ``NUMBA_DISABLE_JIT=1``.

Arguments of the generated functions: ``q`` (8,) (and ``dq`` (8,)), then an array ``k`` of the
phase constants (``kinematics.constant_tuple``: link lengths, signs and sqrt(masses) folded
into the coefficient matrices), then the flat output array ``out`` that they fill (the
outputs of ``kinematics.SHAPES``, row-major, concatenated). ``FINGERPRINT`` ties the file to
the source it was traced from.
"""

from __future__ import annotations

import pathlib
import time
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

N_Q = 8

_Value: TypeAlias = "_Var | float"  # a traced float, or a constant


class _Tape:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str, tuple[str, ...]]] = []  # (name, source, operand names)

    def emit(self, src: str, deps: tuple[str, ...]) -> _Var:
        name = f"t{len(self.lines)}"
        self.lines.append((name, src, deps))
        return _Var(name, self)


def _src(x: _Value) -> str:
    if isinstance(x, _Var):
        return x.name
    v = float(x)
    return f"({v!r})" if v < 0 or (v == 0 and np.signbit(v)) else repr(v)


def _deps(*xs: _Value) -> tuple[str, ...]:
    return tuple(x.name for x in xs if isinstance(x, _Var))


class _Var:
    """A traced float. Operands may be other _Vars or plain floats (constants)."""

    __slots__ = ("name", "tape")

    def __init__(self, name: str, tape: _Tape) -> None:
        self.name, self.tape = name, tape

    def _bin(self, a: _Value, op: str, b: _Value) -> _Value:
        if not isinstance(a, _Var) and not isinstance(b, _Var):  # both constants: fold (same IEEE operation)
            a, b = float(a), float(b)
            return a + b if op == "+" else a - b if op == "-" else a * b
        if op == "+":
            if not isinstance(b, _Var) and float(b) == 0.0:
                return a
            if not isinstance(a, _Var) and float(a) == 0.0:
                return b
        elif op == "-":
            if not isinstance(b, _Var) and float(b) == 0.0:
                return a
            if not isinstance(a, _Var) and float(a) == 0.0:
                return -b
        else:
            for x, y in ((a, b), (b, a)):
                if not isinstance(x, _Var):
                    v = float(x)
                    if v == 0.0:
                        return 0.0
                    if v == 1.0:
                        return y
                    if v == -1.0:
                        return -y
        return self.tape.emit(f"{_src(a)} {op} {_src(b)}", _deps(a, b))

    def __add__(self, o: _Value) -> _Value:
        return self._bin(self, "+", o)

    def __radd__(self, o: _Value) -> _Value:
        return self._bin(o, "+", self)

    def __sub__(self, o: _Value) -> _Value:
        return self._bin(self, "-", o)

    def __rsub__(self, o: _Value) -> _Value:
        return self._bin(o, "-", self)

    def __mul__(self, o: _Value) -> _Value:
        return self._bin(self, "*", o)

    def __rmul__(self, o: _Value) -> _Value:
        return self._bin(o, "*", self)

    def __neg__(self) -> _Var:
        line = self.tape.lines[int(self.name[1:])] if self.name.startswith("t") else None
        if line is not None and line[1].startswith("-") and len(line[2]) == 1 and line[1] == f"-{line[2][0]}":
            return _Var(line[2][0], self.tape)  # -(-x) = x
        return self.tape.emit(f"-{self.name}", (self.name,))

    def __pos__(self) -> _Var:
        return self

    def sin(self) -> _Var:
        return self.tape.emit(f"sin({self.name})", (self.name,))

    def cos(self) -> _Var:
        return self.tape.emit(f"cos({self.name})", (self.name,))


def _leaf_array(tape: _Tape, values: NDArray[np.float64], prefix: str, counter: list[int]) -> NDArray[np.object_]:
    """Object array like ``values``: a leaf variable where values != 0, else 0.0."""
    out = np.full(values.shape, 0.0, dtype=object)
    for idx in zip(*np.nonzero(values)):
        out[idx] = _Var(f"{prefix}{counter[0]}", tape)
        counter[0] += 1
    return out


def _trace(name: str) -> tuple[_Tape, list[str], int, list[_Value]]:
    from asym_biped_env.model import kinematics as K
    from asym_biped_env.params import BipedParams

    tape = _Tape()
    _, with_dq, _ = K.FUNCTIONS[name]
    q = np.array([[_Var(f"q{i + 1}", tape) for i in range(N_Q)]], dtype=object)
    dq = np.array([[_Var(f"dq{i + 1}", tape) for i in range(N_Q)]], dtype=object) if with_dq else None
    args = [f"q{i + 1}" for i in range(N_Q)] + ([f"dq{i + 1}" for i in range(N_Q)] if with_dq else [])
    p = BipedParams()  # any valid parameters: only the pattern of non-zero constants matters
    Kf = K.constants(name, (p.L1, p.L2, p.W, p.L3, p.L4, p.L5), (p.m1, p.m2, p.m3, p.m4, p.m5), p.g)
    counter = [0]
    Kt: K.Constants = {key: _leaf_array(tape, np.asarray(Kf[key]), "k", counter) for key in sorted(Kf)}
    assert counter[0] == len(K.constant_tuple(Kf))
    outs = [np.full((1, *s), 0.0, dtype=object) for s in K.SHAPES[name]]
    getattr(K.CHAIN_EVAL, name)(K._Arena(1, trace=True), q, dq, Kt, outs)
    results = [e for o in outs for e in o.reshape(-1)]
    return tape, args, counter[0], results


def _emit(name: str, doc: str) -> tuple[str, int]:
    tape, args, n_k, results = _trace(name)
    needed = {r.name for r in results if isinstance(r, _Var)}
    kept = []
    for var, src, deps in reversed(tape.lines):
        if var in needed:
            kept.append((var, src))
            needed.update(deps)
    kept.reverse()
    with_dq = any(a.startswith("dq") for a in args)
    sig = ", ".join(["q"] + (["dq"] if with_dq else []) + (["k"] if n_k else []) + ["out"])
    lines = ["@jit", f"def {name}({sig}):", f'    """{doc} Written to the flat ``out`` ({len(results)},)."""']
    for prefix in ("q", "dq") if with_dq else ("q",):
        names = [f"{prefix}{i + 1}" for i in range(N_Q)]
        lines.append(f"    {', '.join(names)} = {', '.join(f'{prefix}[{i}]' for i in range(N_Q))}")
    for i in range(n_k):
        lines.append(f"    k{i} = k[{i}]")
    lines += [f"    {var} = {src}" for var, src in kept]
    lines += [f"    out[{i}] = {_src(r)}" for i, r in enumerate(results)]
    n_ops = len(kept)
    return "\n".join(lines) + "\n", n_ops


DOCS = {
    "mass_rows": "Rows (xyz, mass) of [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)], (15, 9).",
    "mass_jac_rows": "Rows (xyz, mass) of [sqrt(m) J | 0], (15, 9).",
    "points_jacobians": "Masses + swing foot (6, 3), then their Jacobians (6, 3, 8).",
    "dynamics_terms": "As points_jacobians, then the velocity-product accelerations (d/dt J) dq (6, 3).",
    "shin": "Swing-shin rotation R5 (3, 3), then its angular-velocity Jacobian (3, 8).",
    "skeleton": "Knee, hip, swing hip, swing knee, swing foot, torso end (6, 3).",
}


def main() -> None:
    from asym_biped_env.model import kinematics as K

    t0 = time.perf_counter()
    out = [
        '"""Generated by ``python -m asym_biped_env.model._generate`` from ``kinematics.py``. Do not edit."""',
        "# flake8: noqa",
        "from math import cos, sin",
        "",
        "from asym_biped_env._jit import jit",
        "",
        f"FINGERPRINT = {K.fingerprint()!r}",
        "",
    ]
    counts = {}
    for name in K.SHAPES:
        src, counts[name] = _emit(name, DOCS[name])
        out += [src]
    path = pathlib.Path(__file__).with_name("_generated.py")
    path.write_text("\n".join(out))
    summary = ", ".join(f"{k} {v}" for k, v in counts.items())
    print(f"wrote {path} in {time.perf_counter() - t0:.1f} s (operations: {summary})")


if __name__ == "__main__":
    main()
