"""AsymBiped-v0: the single env, the native vector env, their settings and observation layout."""

from asym_biped_env.envs.asym_biped import AsymBipedEnv
from asym_biped_env.envs.config import EnvArgumentError, EnvConfig
from asym_biped_env.envs.observation import ObservationLayout
from asym_biped_env.envs.vector import AsymBipedVectorEnv

__all__ = ["AsymBipedEnv", "AsymBipedVectorEnv", "EnvConfig", "EnvArgumentError", "ObservationLayout"]
