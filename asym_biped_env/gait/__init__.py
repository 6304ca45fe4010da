"""Periodic gaits: design by optimisation, loading and saving, plots. The data structure,
:class:`Gait`, is the constraints layer's (``constraints.gait``); it is re-exported here."""

from asym_biped_env.constraints.gait import Gait, gait_from_reference_orbit
from asym_biped_env.gait.orbit import orbit_roll_profiles

__all__ = ["Gait", "gait_from_reference_orbit", "orbit_roll_profiles"]
