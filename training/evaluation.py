"""Evaluation of step-level policies on AsymBiped-v0: the reference, beta = 0 and SB3 agents.

The evaluation lives in four modules, each with one job:

* :mod:`training.conditions`: the conditions and suites, and ``--env-kwargs`` parsing;
* :mod:`training.agents`: the reference controller and SB3 agents as policies, the shipped agents;
* :mod:`training.rollout`: the seeded episodes of each policy on each condition, and their metrics;
* :mod:`training.report`: the tables, plots and results files, and ``asym-biped evaluate``.

The robots of the mismatch conditions are named in :mod:`training.robots`. This module
re-exports the public names of all of them, so ``from training.evaluation import ...`` keeps
working. Nothing here imports stable-baselines3 or matplotlib at module level: they are
imported when an agent is loaded or a plot is written.
"""

from __future__ import annotations

from training.agents import (
    SHIPPED,
    AgentPolicy,
    cached_reference,
    load_agent,
    pretrained_dir,
    pretrained_names,
    reference_policy,
)
from training.conditions import (
    BASIN_SCALES,
    LOW_FRICTION,
    MISMATCHES,
    OUTPUT_SETS,
    SUITES,
    Condition,
    condition_env_kwargs,
    parse_env_kwargs,
    suite_conditions,
)
from training.report import (
    add_aggregates,
    evaluate_main,
    format_pooled_table,
    format_table,
    method_groups,
    short_table,
    write_plots,
    write_results,
)
from training.rollout import (
    CONTRACTION_FLOOR,
    CONVERGENCE_THRESHOLD,
    WalkerBatch,
    default_policies,
    jsonable,
    run_condition,
    run_policy,
    run_suite,
)

__all__ = ["CONVERGENCE_THRESHOLD", "CONTRACTION_FLOOR", "SUITES", "BASIN_SCALES", "OUTPUT_SETS", "MISMATCHES",
           "LOW_FRICTION", "SHIPPED", "Condition", "method_groups", "pretrained_names", "pretrained_dir",
           "suite_conditions", "condition_env_kwargs", "run_condition", "run_policy", "WalkerBatch", "run_suite",
           "default_policies", "load_agent", "AgentPolicy", "reference_policy", "cached_reference", "add_aggregates",
           "format_table", "format_pooled_table", "short_table", "write_plots", "write_results", "jsonable",
           "parse_env_kwargs", "evaluate_main"]
