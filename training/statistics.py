"""Statistics of seeded evaluations: Wilson intervals, and rliable aggregates over conditions.

* :func:`wilson_interval`: the 95 % Wilson score interval of a success rate (Wilson 1927), which
  stays inside [0, 1] and is honest at 0 % and 100 %, unlike the normal approximation.
* :func:`aggregate`: the interquartile mean (IQM) and the mean over conditions and episodes,
  with stratified-bootstrap 95 % intervals, by rliable (Agarwal et al. 2021, "Deep RL at the
  edge of the statistical precipice"). The score of one episode is the share of the episode's
  steps that it walked (1 for a success); the runs of a method are its episodes (times its
  training seeds, when several agents form one method) and the tasks are the conditions.
  The bootstrap resamples runs within each condition.

rliable is optional (``pip install "asym-biped[stats]"``); it is imported when aggregating.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Z95", "wilson_interval", "episode_scores", "aggregate"]

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval (low, high) of ``successes`` out of ``n``."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, found {successes} of {n}")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, not 1e-18 off
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def episode_scores(results: dict, methods: list[str], conditions: list[str] | None = None) -> np.ndarray:
    """(runs, conditions) scores of the result methods ``methods`` pooled as one method: each
    row one episode of one method, each entry the share of ``max_steps`` that it walked."""
    conds = [c for c in results["conditions"] if conditions is None or c["name"] in conditions]
    if not conds:
        raise ValueError("no condition to aggregate")
    columns = []
    for c in conds:
        missing = [m for m in methods if m not in c["results"]]
        if missing:
            raise ValueError(f"condition {c['name']!r} has no results for {missing}")
        steps = np.concatenate([np.asarray(c["results"][m]["steps"], dtype=float) for m in methods])
        columns.append(steps / results["max_steps"])
    return np.stack(columns, axis=1)


def aggregate(results: dict, groups: dict[str, list[str]] | None = None, conditions: list[str] | None = None,
              reps: int = 2000, seed: int = 0) -> dict:
    """IQM and mean of the episode scores per method group, with 95 % stratified-bootstrap
    intervals: ``{group: {"iqm": [low, point, high], "mean": [...], "runs": n, "conditions": k}}``.

    ``groups`` maps a name to the result methods it pools (say the seeds of one algorithm);
    by default each method is its own group.
    """
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as exc:
        raise ImportError('aggregating with rliable needs the stats extra: pip install "asym-biped[stats]"') from exc

    first = results["conditions"][0]["results"]
    groups = groups or {m: [m] for m in first}
    scores = {name: episode_scores(results, members, conditions) for name, members in groups.items()}
    np.random.seed(seed)  # noqa: NPY002 - rliable's bootstrap draws from numpy's global generator

    def figures(x):
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    points, intervals = rly.get_interval_estimates(scores, figures, reps=reps)
    out = {}
    for name, x in scores.items():
        lo, hi = intervals[name]
        out[name] = {"iqm": [float(lo[0]), float(points[name][0]), float(hi[0])],
                     "mean": [float(lo[1]), float(points[name][1]), float(hi[1])],
                     "runs": int(x.shape[0]), "conditions": int(x.shape[1]), "members": list(groups[name])}
    return out
