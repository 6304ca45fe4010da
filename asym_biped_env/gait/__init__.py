"""Periodic gaits: the data structure, loading, and (later) design by optimisation."""

from asym_biped_env.gait.gait import Gait, gait_from_reference_orbit
from asym_biped_env.gait.orbit import orbit_roll_profiles

__all__ = ["Gait", "gait_from_reference_orbit", "orbit_roll_profiles"]
