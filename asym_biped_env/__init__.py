"""asym-biped: the underactuated asymmetric 3-D five-link biped as a Gymnasium environment."""

from asym_biped_env.model import BipedModel, ImpactResult, Stance
from asym_biped_env.params import BipedParams

__all__ = ["BipedParams", "BipedModel", "ImpactResult", "Stance"]
__version__ = "0.1.0"
