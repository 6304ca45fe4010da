"""Derivation of the biped's kinematics as straight-line code; writes ``_generated.py``.

Run ``python -m asym_biped_env.model._generate`` to regenerate (a few seconds). The frames
follow ``model-conventions`` (stance foot at the origin, heading q0 = 0, z up):

    R1 = Ry(q1) Rx(q2)                 stance shin,  knee  = foot + l_st_shin R1 e_z
    R2 = R1 Ry(q3)                     stance thigh, hip   = knee + l_st_thigh R2 e_z
    R3 = R2 Ry(q4) Rx(q5)              pelvis/torso, hip_sw = hip + w R3 e_y,
                                       torso mass = (hip + hip_sw)/2 + (l_torso/2) R3 e_z
    R4 = R3 Rx(-q6) Ry(-q7)            swing thigh,  knee_sw = hip_sw - l_sw_thigh R4 e_z
    R5 = R4 Ry(-q8)                    swing shin,   foot_sw = knee_sw - l_sw_shin R5 e_z

``w = +W`` in left support and ``-W`` in right support. Point masses sit at link midpoints.

Kinematics of a serial chain of revolute joints, with world joint axes ``a_j``:

* Jacobian column of a point p:   ``dp/dq_j = a_j x (p - o_j)``, o_j a point on axis j;
* frame angular velocity:         ``W_j = W_{j-1} + a_j dq_j``;
* velocity-product angular accel: ``alpha_j = alpha_{j-1} + (W_{j-1} x a_j) dq_j``;
* velocity-product acceleration of a link vector r fixed in a frame (W, alpha):
  ``alpha x r + W x (W x r)``; a point's is the sum over the link vectors leading to it.

The generated functions (each returns a flat tuple of its non-constant entries;
``LAYOUT[name]`` holds the total size, the flat indices returned, and the non-zero
constants as (index, value)):

* ``points_jacobians``: the five masses and the swing foot (6, 3), then d/dq (6, 3, 8);
* ``dynamics_terms``: as above, then the velocity-product accelerations (6, 3);
* ``shin``: the swing-shin rotation R5 (3, 3), then its angular-velocity Jacobian (3, 8);
* ``skeleton``: knee, hip, swing hip, swing knee, swing foot, torso end (6, 3).

The same source is compiled twice, with ``math`` (one robot on Python floats) and with
``numpy`` (arrays of robots), by ``kinematics.py``.
"""

from __future__ import annotations

import pathlib
import time

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

N_Q = 8


class _Program:
    """Straight-line code: every non-trivial intermediate gets its own variable."""

    def __init__(self) -> None:
        self.lines: list[tuple[sp.Symbol, sp.Expr]] = []

    def let(self, expr):
        expr = sp.sympify(expr)
        if expr.is_Atom or (-expr).is_Atom:
            return expr
        sym = sp.Symbol(f"t{len(self.lines)}", real=True)
        self.lines.append((sym, expr))
        return sym

    def vec(self, v):
        return sp.Matrix([self.let(e) for e in v])

    def mat(self, m):
        return sp.Matrix(3, 3, [self.let(e) for e in m])


def _cross(a, b):
    return sp.Matrix([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _build(outputs: str):
    q = sp.symbols("q1:9", real=True)
    dq = sp.symbols("dq1:9", real=True)
    lengths = sp.symbols("l_st_shin l_st_thigh w l_torso l_sw_thigh l_sw_shin", real=True)
    l_st_shin, l_st_thigh, w, l_torso, l_sw_thigh, l_sw_shin = lengths
    prog = _Program()
    s = [prog.let(sp.sin(x)) for x in q]
    c = [prog.let(sp.cos(x)) for x in q]

    def rx(i, sign=1):
        ci, si = c[i], sign * s[i]
        return sp.Matrix([[1, 0, 0], [0, ci, -si], [0, si, ci]])

    def ry(i, sign=1):
        ci, si = c[i], sign * s[i]
        return sp.Matrix([[ci, 0, si], [0, 1, 0], [-si, 0, ci]])

    ex, ey, ez = sp.Matrix([1, 0, 0]), sp.Matrix([0, 1, 0]), sp.Matrix([0, 0, 1])
    ry1 = ry(0)
    r1 = prog.mat(ry1 * rx(1))
    r2 = prog.mat(r1 * ry(2))
    r2y4 = prog.mat(r2 * ry(3))
    r3 = prog.mat(r2y4 * rx(4))
    r3x6 = prog.mat(r3 * rx(5, -1))
    r4 = prog.mat(r3x6 * ry(6, -1))
    r5 = prog.mat(r4 * ry(7, -1))

    # World joint axes a_1..a_8 (joints 6, 7, 8 turn by -q).
    axes = [ey, ry1 * ex, r1 * ey, r2 * ey, r2y4 * ex, -(r3 * ex), -(r3x6 * ey), -(r4 * ey)]
    axes = [prog.vec(a) for a in axes]

    # Link vectors, each fixed in one frame (index into the frame list below).
    shin_st = prog.vec(l_st_shin * r1 * ez)
    thigh_st = prog.vec(l_st_thigh * r2 * ez)
    hip_vec = prog.vec(w * r3 * ey)
    torso_half = prog.vec((l_torso / 2) * r3 * ez)
    thigh_sw = prog.vec(-l_sw_thigh * r4 * ez)
    shin_sw = prog.vec(-l_sw_shin * r5 * ez)

    knee = shin_st
    hip = prog.vec(knee + thigh_st)
    hip_sw = prog.vec(hip + hip_vec)
    knee_sw = prog.vec(hip_sw + thigh_sw)
    foot_sw = prog.vec(knee_sw + shin_sw)
    half = sp.Rational(1, 2)
    masses = [
        prog.vec(half * shin_st),
        prog.vec(knee + half * thigh_st),
        prog.vec(hip + half * hip_vec + torso_half),
        prog.vec(hip_sw + half * thigh_sw),
        prog.vec(knee_sw + half * shin_sw),
    ]
    points = masses + [foot_sw]
    zero = sp.zeros(3, 1)
    origins = [zero, zero, knee, hip, hip, hip_sw, hip_sw, knee_sw]  # a point on each axis
    n_joints = [2, 3, 5, 7, 8, 8]  # joints that move each point

    result = []
    if outputs == "skeleton":
        torso_end = prog.vec(hip + half * hip_vec + 2 * torso_half)
        for p in (knee, hip, hip_sw, knee_sw, foot_sw, torso_end):
            result += list(p)
        return q, dq, lengths, prog, result
    if outputs == "shin":
        result = list(r5) + [axes[j][i] for i in range(3) for j in range(N_Q)]
        return q, dq, lengths, prog, result

    jacobians = []
    for p, n in zip(points, n_joints):
        cols = [prog.vec(_cross(axes[j], p - origins[j])) if j < n else zero for j in range(N_Q)]
        jacobians.append(cols)
    result = [e for p in points for e in p]
    result += [jacobians[i][j][k] for i in range(6) for k in range(3) for j in range(N_Q)]
    if outputs == "points_jacobians":
        return q, dq, lengths, prog, result

    # Angular velocity W and velocity-product angular acceleration alpha after each joint.
    omega, alpha = zero, zero
    frames = {}
    for j in range(N_Q):
        alpha = prog.vec(alpha + _cross(omega, axes[j]) * dq[j])
        omega = prog.vec(omega + axes[j] * dq[j])
        frames[j + 1] = (omega, alpha)
    f1, f2, f3, f4, f5 = frames[2], frames[3], frames[5], frames[7], frames[8]

    def link_bias(r, frame):
        om, al = frame
        return prog.vec(_cross(al, r) + _cross(om, _cross(om, r)))

    b_shin_st = link_bias(shin_st, f1)
    b_thigh_st = link_bias(thigh_st, f2)
    b_hip = link_bias(hip_vec, f3)
    b_torso = link_bias(torso_half, f3)
    b_thigh_sw = link_bias(thigh_sw, f4)
    b_shin_sw = link_bias(shin_sw, f5)
    b_knee = b_shin_st
    b_hip_pt = prog.vec(b_knee + b_thigh_st)
    b_hip_sw = prog.vec(b_hip_pt + b_hip)
    b_knee_sw = prog.vec(b_hip_sw + b_thigh_sw)
    bias = [
        half * b_shin_st,
        b_knee + half * b_thigh_st,
        b_hip_pt + half * b_hip + b_torso,
        b_hip_sw + half * b_thigh_sw,
        b_knee_sw + half * b_shin_sw,
        b_knee_sw + b_shin_sw,
    ]
    result += [e for b in bias for e in b]
    return q, dq, lengths, prog, result


def _emit(name: str, outputs: str, with_dq: bool, with_lengths: bool, doc: str):
    q, dq, lengths, prog, exprs = _build(outputs)
    args = list(q) + (list(dq) if with_dq else []) + (list(lengths) if with_lengths else [])
    exprs = [sp.sympify(e) for e in exprs]
    index = [i for i, e in enumerate(exprs) if e != 0 and not e.is_number]
    constants = [(i, float(e)) for i, e in enumerate(exprs) if e != 0 and e.is_number]
    # Keep only the lines the outputs need.
    needed: set = set()
    for i in index:
        needed |= exprs[i].free_symbols
    kept = []
    for sym, e in reversed(prog.lines):
        if sym in needed:
            kept.append((sym, e))
            needed |= e.free_symbols
    kept.reverse()
    printer = PythonCodePrinter({"fully_qualified_modules": False})
    lines = [f"def {name}({', '.join(str(a) for a in args)}):", f'    """{doc}"""']
    lines += [f"    {sym} = {printer.doprint(e)}" for sym, e in kept]
    lines.append("    return (")
    lines += [f"        {printer.doprint(exprs[i])}," for i in index]
    lines.append("    )")
    return "\n".join(lines) + "\n", (len(exprs), index, constants)


def main() -> None:
    t0 = time.perf_counter()
    out = [
        '"""Generated by ``python -m asym_biped_env.model._generate``. Do not edit."""',
        "# flake8: noqa",
        "# The names sin and cos are injected by kinematics.py (math or numpy).",
        "",
    ]
    specs = [
        ("points_jacobians", "points_jacobians", False, True,
         "Masses + swing foot (6, 3), then their Jacobians (6, 3, 8)."),
        ("dynamics_terms", "dynamics_terms", True, True,
         "As points_jacobians, then the velocity-product accelerations (d/dt J) dq (6, 3)."),
        ("shin", "shin", False, False,
         "Swing-shin rotation R5 (3, 3), then its angular-velocity Jacobian (3, 8)."),
        ("skeleton", "skeleton", False, True,
         "Knee, hip, swing hip, swing knee, swing foot, torso end (6, 3)."),
    ]
    layout = {}
    for name, outputs, with_dq, with_lengths, doc in specs:
        src, layout[name] = _emit(name, outputs, with_dq, with_lengths, doc)
        out.append(src)
    out.append("LAYOUT = {")
    for name, (n, idx, constants) in layout.items():
        out.append(f"    {name!r}: ({n}, {idx!r}, {constants!r}),")
    out.append("}")
    path = pathlib.Path(__file__).with_name("_generated.py")
    path.write_text("\n".join(out) + "\n")
    print(f"wrote {path} in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
