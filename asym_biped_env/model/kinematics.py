"""Evaluation of the generated kinematics for one robot or for arrays of robots.

``_generated.py`` (written by ``_generate.py``) is compiled twice: with ``math`` for one
robot on Python floats, which avoids numpy's per-call overhead, and with ``numpy`` for a
batch, where every symbol is an array of shape (N,). Both return the same flat tuples; this
module scatters them into arrays of the documented shapes.
"""

from __future__ import annotations

import math
import pathlib
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.model import _generated

__all__ = ["N_POINTS", "FOOT", "evaluate"]

N_POINTS = 6  # five point masses, then the swing foot
FOOT = 5  # index of the swing foot among the points

_SOURCE = pathlib.Path(_generated.__file__).read_text()


def _compile(namespace: dict) -> dict[str, Callable]:
    exec(compile(_SOURCE, _generated.__file__, "exec"), namespace)
    return namespace


_SCALAR = _compile({"sin": math.sin, "cos": math.cos, "sqrt": math.sqrt})
_ARRAY = _compile({"sin": np.sin, "cos": np.cos, "sqrt": np.sqrt})


class _Layout:
    __slots__ = ("size", "index", "const_index", "const_value")

    def __init__(self, size: int, index: list[int], constants: list[tuple[int, float]]):
        self.size = size
        self.index = np.asarray(index, dtype=np.intp)
        self.const_index = np.asarray([i for i, _ in constants], dtype=np.intp)
        self.const_value = np.asarray([v for _, v in constants], dtype=float)


_LAYOUTS = {name: _Layout(*spec) for name, spec in _generated.LAYOUT.items()}


def evaluate(name: str, args: list) -> NDArray[np.float64]:
    """Evaluate generated function ``name``; returns a flat (size,) or (N, size) array.

    ``args`` are the function's scalar arguments: Python floats (one robot) or arrays of
    shape (N,) (a batch; lengths may also be floats).
    """
    layout = _LAYOUTS[name]
    if all(isinstance(a, float) for a in args):
        values = _SCALAR[name](*args)
        out = np.zeros(layout.size)
        out[layout.index] = values
    else:
        values = _ARRAY[name](*args)
        n = max(np.shape(a)[0] for a in args if np.ndim(a))
        out = np.zeros((n, layout.size))
        out[:, layout.index] = np.array(values).T
    if layout.const_index.size:
        out[..., layout.const_index] = layout.const_value
    return out
