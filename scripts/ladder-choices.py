#!/usr/bin/env python3
"""What the ladder's one-standard-error rule costs or buys, read from committed sweep rows.

Every fit whose stage chose its budget on the ladder (`src/learn/path.rs`) logs each
candidate budget's held-out objective and, beside it, its error against the expert's clean
actions on the same held-out rows (a diagnostic no selection sees). For each grid and
learner this prints how often the kept budget (the smallest within one standard error of
the best objective) differs from the best objective's own, and the expert error at each:
the geometric mean of best / kept over the fits where they differ (below 1: taking the best
objective would have been closer to the expert) and the mean of each over all fits.

Usage, from the project root:

    scripts/ladder-choices.py [RESULTS.jsonl ...]      (default: results/*.jsonl)
"""

import collections
import glob
import json
import math
import sys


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
                fits[(grid, row["learner"])].append((kept, best, ladder["chosen"] != ladder["best"]))
    print(f"{'grid':28} {'learner':9} fits differ closer  best/kept  mean kept  mean best")
    for (grid, learner), v in sorted(fits.items()):
        differ = [(k, b) for k, b, d in v if d and k > 0 and b > 0]
        ratio = math.exp(sum(math.log(b / k) for k, b in differ) / len(differ)) if differ else 1.0
        closer = sum(b < k for k, b in differ)
        kept, best = (sum(x[i] for x in v) / len(v) for i in (0, 1))
        print(f"{grid:28} {learner:9} {len(v):4} {len(differ):6} {closer:6} {ratio:10.3f} {kept:10.4g} {best:10.4g}")


if __name__ == "__main__":
    main(sys.argv[1:] or sorted(glob.glob("results/*.jsonl")))
