"""Controlled variables and output selections (paper Sect. 3.1, Eq. 8-12).

The controlled variables are linear in q (Eq. 9, ``C = T q``):

==============  ==========================================================  =========
name            definition                                                   units
==============  ==========================================================  =========
``q3``..``q8``  the actuated joints ``q_a``                                  rad
``q_Tor_L``     torso pitch, ``q1 + q3 + q4``                                rad
``q_Tor_F``     torso roll, ``q2 + q5``                                      rad
``q_Hip_F``     frontal hip angle, ``q5 - q6``                               rad
``x_cm``        lateral centre of mass (the y axis, across the walking       m
                direction), linearised at the phase's pre-impact
                configuration ``q_v^-``
``x_cm_walk``   centre of mass along the walking axis (x), linearised the    m
                same way
==============  ==========================================================  =========

With ``q = Psi [theta, q2, q_a]`` (Eq. 11, ``q1 = -theta - q3 / 2``) a selection of six
variables gives ``C_v = [M11 M12 M13] [theta, q2, q_a]`` (Eq. 12). On the zero-dynamics
manifold ``q_a = q_a*(theta) + h(theta) - N (q2 - q2*(theta))`` with ``N = M13^-1 M12``:
the restricted Poincare map depends on the selection only through N.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias, cast

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.model.biped import N_Q, N_U, BipedModel, Stance

__all__ = [
    "VARIABLES", "PAPER_C1", "PAPER_C2", "ACTUATED", "WALKING_COM", "SELECTIONS",
    "OutputMatrices", "PSI", "controlled_variable_rows", "output_matrices", "resolve_selection",
    "M13ConditionError",
]

ACTUATED = ("q3", "q4", "q5", "q6", "q7", "q8")
PAPER_C1 = ("q_Tor_L", "q4", "x_cm", "q_Hip_F", "q7", "q8")  # Sect. 4, left support
PAPER_C2 = ("q_Tor_L", "q4", "q_Tor_F", "x_cm", "q7", "q8")  # Sect. 4, right support
WALKING_COM = ("x_cm_walk", "q4", "q5", "q6", "q7", "q8")  # stance knee replaced by the walking-axis COM

# Named selections: (left-support names, right-support names).
# An output selection as the API takes it: a name of SELECTIONS, or (left names, right names).
OutputSelection: TypeAlias = "str | Sequence[Sequence[str]]"
SELECTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "actuated": (ACTUATED, ACTUATED),
    "paper": (PAPER_C1, PAPER_C2),
    "walking_com": (WALKING_COM, WALKING_COM),
}

_JOINT_VARIABLES = {f"q{i}": i - 1 for i in range(1, N_Q + 1)}
VARIABLES = (*ACTUATED, "q_Tor_L", "q_Tor_F", "q_Hip_F", "x_cm", "x_cm_walk")

# Eq. (11): q = PSI [theta, q2, q3..q8], with theta = -q1 - q3/2.
PSI = np.zeros((N_Q, N_Q))
PSI[0, 0] = -1.0
PSI[0, 2] = -0.5
PSI[1, 1] = 1.0
PSI[2:, 2:] = np.eye(N_U)
PSI.setflags(write=False)

M13_CONDITION_LIMIT = 1e6


class M13ConditionError(ValueError):
    """The selected controlled variables do not determine q_a: M13 is (nearly) singular."""


def controlled_variable_rows(model: BipedModel, names: Sequence[str], stance: Stance,
                             q_minus: NDArray) -> NDArray:
    """(len(names), 8) rows of T (Eq. 9) for the named variables; ``x_cm`` rows at ``q_minus``."""
    com_jac = None
    rows = []
    for name in names:
        row = np.zeros(N_Q)
        if name in _JOINT_VARIABLES and name not in ("q1", "q2"):
            row[_JOINT_VARIABLES[name]] = 1.0
        elif name == "q_Tor_L":
            row[[0, 2, 3]] = 1.0
        elif name == "q_Tor_F":
            row[[1, 4]] = 1.0
        elif name == "q_Hip_F":
            row[4], row[5] = 1.0, -1.0
        elif name in ("x_cm", "x_cm_walk"):
            if com_jac is None:
                com_jac = model.com_jacobian(q_minus, stance)
            row = com_jac[1 if name == "x_cm" else 0].copy()
        else:
            raise ValueError(f"unknown controlled variable {name!r}; expected one of {VARIABLES}")
        rows.append(row)
    return np.array(rows)


@dataclass(frozen=True)
class OutputMatrices:
    """The selection compiled for one phase (Eq. 12)."""

    names: tuple[str, ...]
    M11: NDArray[np.float64]  # (6,)
    M12: NDArray[np.float64]  # (6,)
    M13: NDArray[np.float64]  # (6, 6)
    N: NDArray[np.float64]  # (6,) M13^-1 M12: gain from the roll error q2 - q2* into q_a
    condition_M13: float

    @property
    def uses_roll(self) -> bool:
        """True when the outputs depend on q2, so q2*(theta) is needed."""
        return bool(np.any(np.abs(self.N) > 1e-14))


def output_matrices(model: BipedModel, names: Sequence[str], stance: Stance,
                    q_minus: NDArray) -> OutputMatrices:
    """Compile a selection of six controlled variables for one phase."""
    names = tuple(names)
    if len(names) != N_U:
        raise ValueError(f"an output selection needs {N_U} controlled variables, found {len(names)}: {names}")
    if len(set(names)) != len(names):
        raise ValueError(f"output selection repeats a variable: {names}")
    M = controlled_variable_rows(model, names, stance, np.asarray(q_minus, dtype=float)) @ PSI
    M11, M12, M13 = M[:, 0], M[:, 1], M[:, 2:]
    cond = float(np.linalg.cond(M13))
    if not np.isfinite(cond) or cond > M13_CONDITION_LIMIT:
        raise M13ConditionError(
            f"output selection {names} in {Stance(stance).name} support: M13 is singular or badly "
            f"conditioned (condition number {cond:.3g} > {M13_CONDITION_LIMIT:.0e}); the "
            f"variables do not determine the actuated joints")
    N = cast(NDArray[np.float64], np.linalg.solve(M13, M12))  # numpy's stubs widen float64 to floating
    return OutputMatrices(names, M11, M12, M13, N, cond)


def resolve_selection(selection: OutputSelection) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """A named selection, or a pair of name lists (left, right), as two name tuples."""
    if isinstance(selection, str):
        try:
            return SELECTIONS[selection]
        except KeyError:
            raise ValueError(f"unknown output selection {selection!r}; expected one of "
                             f"{sorted(SELECTIONS)} or a pair of lists of {VARIABLES}") from None
    try:
        left, right = selection
        return tuple(left), tuple(right)
    except (TypeError, ValueError):
        raise ValueError("outputs must be a selection name or (left names, right names), "
                         f"found {selection!r}") from None
