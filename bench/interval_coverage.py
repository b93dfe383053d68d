"""Coverage of the report's 95% intervals by simulation (the statistics issue's layouts).

Prints a table and writes bench/results/interval_coverage.json. The synthetic design is the
one the tests use: true per-task rates from U(0.2, 0.8), seed-to-seed SD 0.1, two variants
evaluated on the same episodes.

    python bench/interval_coverage.py --studies 1000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.ablate.report.test_uncertainty import posterior, synthetic_study

LAYOUTS = [(6, 1, 20), (6, 3, 10), (6, 1, 5), (4, 3, 20)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=int, default=1000)
    parser.add_argument("--reps", type=int, default=1000)
    args = parser.parse_args()
    rows = []
    for tasks, seeds, episodes in LAYOUTS:
        rng = np.random.default_rng(7)
        hits, widths = np.zeros(2), np.zeros(2)
        for i in range(args.studies):
            evidence, true_mean, true_delta = synthetic_study(rng, tasks, seeds, episodes)
            post = posterior(evidence, reps=args.reps, seed=i)
            for j, (ci, truth) in enumerate(
                ((post.mean("x"), true_mean), (post.delta("x", "y").interval, true_delta))
            ):
                hits[j] += ci.low <= truth <= ci.high
                widths[j] += ci.high - ci.low
        cov, wid = hits / args.studies, 100 * widths / args.studies
        rows.append({"tasks": tasks, "seeds": seeds, "episodes": episodes,
                     "mean_coverage": cov[0], "delta_coverage": cov[1],
                     "mean_width_pp": wid[0], "delta_width_pp": wid[1]})  # fmt: skip
    print(f"{'layout':>22} {'mean cov':>9} {'Δ cov':>7} {'mean width':>11} {'Δ width':>8}")
    for r in rows:
        layout = f"{r['tasks']}t x {r['seeds']}s x {r['episodes']}ep"
        print(
            f"{layout:>22} {r['mean_coverage']:9.3f} {r['delta_coverage']:7.3f} "
            f"{r['mean_width_pp']:10.1f}pp {r['delta_width_pp']:7.1f}pp"
        )
    out = Path(__file__).parent / "results" / "interval_coverage.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"studies": args.studies, "reps": args.reps, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
