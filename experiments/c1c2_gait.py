"""Study: a gait for the paper's C1/C2 from the orbits on which they are regular (issue 25, part 1)

On the shipped gaits C1's decoupling determinant changes sign in left support, so the pipeline
``asym-biped gait design --gait paper-outputs`` (from the default gait) finds no gait. The
independent study's two orbits in ``tests/data/c1_regular_orbits.json`` keep it at one sign
(C1's sigma_min 0.017 / 0.021, C2's 0.089 / 0.087) but break the default margins (left friction
ratio 0.64-0.72, F_n 20-22 N, the swing foot 1.7 mm below ground, a foot gap of 3.3 cm). This
study starts that pipeline (``gait.pipeline.design_paper_outputs_gait``: SLSQP rounds on effort
per distance under the default margins and C1/C2's sigma_min >= 0.05) from one of them, with the
accepted points at most ``--check-step`` apart, then checks the closed orbit on the 0.5 ms dense
output.

A checkpoint after every round (``checkpoint.json`` in ``--out``) lets a run resume. It writes
``paper_gait.json`` when the dense check passes, else ``candidate.json`` with the evidence.
``--start GAIT.json`` continues a gait file this study wrote (its rounds count toward
``--rounds``) instead of an orbit; ``--min-sigma`` is the C1/C2 sigma_min the rounds and the
dense check keep (default 0.05).

    python experiments/c1c2_gait.py [--orbit runC1C2 | --start GAIT.json] [--out runs/c1c2-gait]
        [--check-step 0.0005] [--rounds 4] [--min-sigma 0.05]
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from asym_biped_env.gait import pipeline
from asym_biped_env.params import BipedParams

ORBITS = pathlib.Path(__file__).resolve().parents[1] / "tests" / "data" / "c1_regular_orbits.json"


def orbit_checkpoint(name: str) -> dict:
    """The orbit ``name`` of ORBITS in the pipeline's checkpoint format (left support's free Bezier
    rows 2 and 3, both pre-impact states), with an empty design log."""
    orbits = {o["name"]: o for o in json.loads(ORBITS.read_text())["orbits"]}
    if name not in orbits:
        raise ValueError(f"unknown orbit {name!r}; expected one of {sorted(orbits)}")
    orbit = orbits[name]
    alpha = np.zeros((6, 6))
    alpha[2], alpha[3] = orbit["alpha_1_2"], orbit["alpha_1_3"]
    return {"format": "asym-biped-gait-checkpoint/1", "params": BipedParams().to_dict(),
            "x_minus": {"left": orbit["x1_minus"], "right": orbit["x2_minus"]},
            "phases": {"left": {"alpha": alpha.tolist()}}, "design": {"stages": [], "runtime_s": 0.0}}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orbit", default="runC1C2", help="runC1C2 or runC1C2b")
    parser.add_argument("--start", default=None, help="a gait file this study wrote, instead of --orbit")
    parser.add_argument("--min-sigma", type=float, default=pipeline.PAPER_OUTPUTS_LIMITS.min_decoupling_sigma,
                        help="C1/C2's smallest sigma_min along both steps (default %(default)s)")
    parser.add_argument("--out", default="runs/c1c2-gait")
    parser.add_argument("--check-step", type=float, default=5e-4, help="s between the constrained points")
    parser.add_argument("--rounds", type=int, default=len(pipeline.PAPER_OUTPUTS_ROUNDS),
                        help="SLSQP rounds in all (100 iterations each), counting a resumed run's")
    args = parser.parse_args(argv)
    if args.min_sigma <= 0:
        parser.error(f"--min-sigma must be positive, found {args.min_sigma}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.json"
    if checkpoint.exists():
        start = json.loads(checkpoint.read_text())
    else:
        start = json.loads(pathlib.Path(args.start).read_text()) if args.start else orbit_checkpoint(args.orbit)
    limits = replace(pipeline.PAPER_OUTPUTS_LIMITS, min_decoupling_sigma=args.min_sigma)

    def keep(data: dict) -> None:
        checkpoint.write_text(json.dumps(data))
        print(f"round {sum(st['stage'] == 'optimal' for st in data['design']['stages'])}: "
              f"{data['design']['stages'][-1].get('message')}", flush=True)

    try:
        data = pipeline.design_paper_outputs_gait(start=start, checkpoint=keep, check_step=args.check_step,
                                                  rounds=(pipeline.PAPER_OUTPUTS_ROUNDS[0],) * args.rounds,
                                                  limits=limits)
    except pipeline.NoGaitFound as exc:
        (out / "candidate.json").write_text(json.dumps(exc.data))
        print(f"no gait: {exc}")
        return 1
    (out / "paper_gait.json").write_text(json.dumps(data))
    print(f"wrote {out / 'paper_gait.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
