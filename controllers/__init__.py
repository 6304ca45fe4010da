"""Step-level policies that choose beta_v: the event-based reference controller, baselines, and
the residual wrappers whose agents correct the reference."""

from controllers.event_based import DESIGNS, EventBasedController, RankDeficientError, ZeroAction
from controllers.residual import DEFAULT_RESIDUAL_SCALE, ResidualVectorWrapper, ResidualWrapper

__all__ = ["EventBasedController", "ZeroAction", "DESIGNS", "RankDeficientError", "ResidualWrapper",
           "ResidualVectorWrapper", "DEFAULT_RESIDUAL_SCALE"]
