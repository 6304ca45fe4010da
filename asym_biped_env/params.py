"""Physical parameters of the asymmetric 3-D five-link biped (paper Fig. 1).

Leg naming follows the paper: the *left* leg is shin L1/m1 and thigh L2/m2, the torso is
L3/m3, the *right* leg is thigh L4/m4 and shin L5/m5. Every link is a point mass at its
midpoint; ``W`` is the full hip-to-hip distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

__all__ = ["BipedParams"]


@dataclass(frozen=True)
class BipedParams:
    """Link lengths and masses of the biped. Defaults are the paper's Fig. 1 values."""

    L1: float = 0.275  # m, left shin length
    L2: float = 0.275  # m, left thigh length
    L3: float = 0.05  # m, torso length (hip midpoint to torso end; mass at L3/2)
    L4: float = 0.274  # m, right thigh length
    L5: float = 0.274  # m, right shin length
    W: float = 0.15  # m, hip width (left hip to right hip)
    m1: float = 0.875  # kg, left shin mass
    m2: float = 0.875  # kg, left thigh mass
    m3: float = 5.5  # kg, torso mass
    m4: float = 0.85  # kg, right thigh mass
    m5: float = 0.85  # kg, right shin mass
    g: float = 9.81  # m/s^2, gravitational acceleration

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(
                    f"BipedParams.{f.name} must be a real number, found {value!r} "
                    f"of type {type(value).__name__}"
                )
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(
                    f"BipedParams.{f.name} must be finite and positive, found {value!r}"
                )
            object.__setattr__(self, f.name, float(value))

    @classmethod
    def symmetric(cls, base: BipedParams | None = None) -> BipedParams:
        """Both legs equal to the mean of the two legs of ``base`` (default: Fig. 1)."""
        p = cls() if base is None else base
        shin = 0.5 * (p.L1 + p.L5)
        thigh = 0.5 * (p.L2 + p.L4)
        m_shin = 0.5 * (p.m1 + p.m5)
        m_thigh = 0.5 * (p.m2 + p.m4)
        return replace(p, L1=shin, L5=shin, L2=thigh, L4=thigh,
                       m1=m_shin, m5=m_shin, m2=m_thigh, m4=m_thigh)

    def mirrored(self) -> BipedParams:
        """The same robot with its left and right legs swapped."""
        return replace(self, L1=self.L5, L2=self.L4, L4=self.L2, L5=self.L1,
                       m1=self.m5, m2=self.m4, m4=self.m2, m5=self.m1)

    @property
    def total_mass(self) -> float:
        """kg, sum of the five link masses."""
        return self.m1 + self.m2 + self.m3 + self.m4 + self.m5

    def to_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> BipedParams:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown BipedParams fields {unknown}; expected a subset of {sorted(known)}")
        return cls(**data)
