"""Step-level policies that choose beta_v: the event-based reference controller and baselines."""

from controllers.event_based import DESIGNS, EventBasedController, RankDeficientError, ZeroAction

__all__ = ["EventBasedController", "ZeroAction", "DESIGNS", "RankDeficientError"]
