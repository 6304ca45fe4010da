"""One walking step: zero-dynamics or full-order integration to the guard, and validity checks."""

from asym_biped_env.hybrid.step import (
    FAILURE_REASONS,
    StepOptions,
    StepResult,
    simulate_step,
    simulate_steps,
)

__all__ = ["FAILURE_REASONS", "StepOptions", "StepResult", "simulate_step", "simulate_steps"]
