"""asym-biped: the underactuated asymmetric 3-D five-link biped as a Gymnasium environment."""

from gymnasium.envs.registration import register, registry

from asym_biped_env import envs  # asym_biped_env.envs.AsymBipedEnv, without another import (0.1 s)
from asym_biped_env.gait.io import load_gait
from asym_biped_env.model import BipedModel, ImpactResult, Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.published import PAPER_WALK_STEPS

__all__ = ["BipedParams", "BipedModel", "ImpactResult", "Stance", "load_gait", "envs"]
__version__ = "0.1.0"

if "AsymBiped-v0" not in registry:
    register(
        id="AsymBiped-v0",
        entry_point="asym_biped_env.envs.asym_biped:AsymBipedEnv",
        vector_entry_point="asym_biped_env.envs.vector:AsymBipedVectorEnv",
        max_episode_steps=PAPER_WALK_STEPS,  # 25 walking cycles, as in the paper's Fig. 6
    )
