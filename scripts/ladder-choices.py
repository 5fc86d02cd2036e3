#!/usr/bin/env python3
"""What the ladder's one-standard-error rule costs or buys, read from committed sweep rows.

Every fit whose stage chose its budget on the ladder (`src/learn/path.rs`) logs each
candidate budget's held-out objective and, beside it, its error against the expert's clean
actions on the same held-out rows (a diagnostic no selection sees). For each grid and
learner this prints how often the kept budget (the smallest within one standard error of
the best objective) differs from the best objective's own, and the expert error at each:
the geometric mean of best / kept over the fits where they differ (below 1: taking the best
objective would have been closer to the expert) and the mean of each over all fits. Beside
them, a third rule: the smallest budget from which every budget up to the best is within
one standard error (the kept one, unless a budget between it and the best is not), as
`contig / kept` over the fits where it differs from the kept one. Read from ladders that
stopped two budgets after the kept one, so a rule that keeps later budgets is measured on
the budgets that were run.

Usage, from the project root:

    scripts/ladder-choices.py [RESULTS.jsonl ...]      (default: results/*.jsonl)
"""

import collections
import glob
import json
import math
import sys


def contiguous(candidates, best):
    """The smallest index from which every candidate up to `best` is within one se of it."""
    i = best
    while i > 0 and candidates[i - 1]["objective"] - candidates[best]["objective"] <= candidates[i - 1]["se"]:
        i -= 1
    return i


def geometric_ratio(pairs):
    """exp(mean log(b / a)) over pairs (a, b) of positive errors; 1 for none."""
    pairs = [(a, b) for a, b in pairs if a > 0 and b > 0]
    return math.exp(sum(math.log(b / a) for a, b in pairs) / len(pairs)) if pairs else 1.0


def main(paths):
    fits = collections.defaultdict(list)
    for path in paths:
        grid = path.rsplit("/", 1)[-1].removesuffix(".jsonl")
        for line in open(path):
            row = json.loads(line)
            for stage in row.get("fit", {}).get("stages", []):
                ladder = stage.get("path")
                if not ladder or "expert_mse" not in ladder["candidates"][0]:
                    continue
                c = ladder["candidates"]
                kept, best = c[ladder["chosen"]]["expert_mse"], c[ladder["best"]]["expert_mse"]
                contig = contiguous(c, ladder["best"])
                fits[(grid, row["learner"])].append(
                    (kept, best, ladder["chosen"] != ladder["best"], c[contig]["expert_mse"], contig != ladder["chosen"])
                )
    print(f"{'grid':28} {'learner':9} fits differ closer  best/kept  mean kept  mean best  differ contig/kept")
    for (grid, learner), v in sorted(fits.items()):
        differ = [(k, b) for k, b, d, _, _ in v if d and k > 0 and b > 0]
        ratio = geometric_ratio(differ)
        closer = sum(b < k for k, b in differ)
        kept, best = (sum(x[i] for x in v) / len(v) for i in (0, 1))
        contig = [(k, c) for k, _, _, c, d in v if d]
        print(
            f"{grid:28} {learner:9} {len(v):4} {len(differ):6} {closer:6} {ratio:10.3f} {kept:10.4g} {best:10.4g}"
            f" {len(contig):7} {geometric_ratio(contig):11.3f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:] or sorted(glob.glob("results/*.jsonl")))
