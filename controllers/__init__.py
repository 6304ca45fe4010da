"""Step-level policies that choose beta_v: the event-based reference controller, baselines, the
residual wrappers whose agents correct the reference, and the opening-step wrapper whose agents
walk on from another policy's first step."""

from controllers.event_based import DESIGNS, EventBasedController, RankDeficientError, ZeroAction
from controllers.opening import OpeningStepVectorWrapper
from controllers.residual import DEFAULT_RESIDUAL_SCALE, ResidualVectorWrapper, ResidualWrapper

__all__ = ["EventBasedController", "ZeroAction", "DESIGNS", "RankDeficientError", "ResidualWrapper",
           "ResidualVectorWrapper", "DEFAULT_RESIDUAL_SCALE", "OpeningStepVectorWrapper"]
