"""Periodic gaits: the data structure, loading, and (later) design by optimisation."""

from asym_biped_env.gait.gait import Gait, gait_from_reference_orbit

__all__ = ["Gait", "gait_from_reference_orbit"]
