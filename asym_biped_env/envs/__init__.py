"""AsymBiped-v0: the single env, the native vector env and rendering."""

from asym_biped_env.envs.asym_biped import AsymBipedEnv
from asym_biped_env.envs.vector import AsymBipedVectorEnv

__all__ = ["AsymBipedEnv", "AsymBipedVectorEnv"]
