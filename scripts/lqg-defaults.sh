#!/usr/bin/env bash
# Every learner with its defaults on the paper's LQG system, through the command line only:
# the figures that tests/it/learners.rs states beside its bounds. Usage, from the project
# root after a release build:
#
#   scripts/lqg-defaults.sh [SEED ...]      (default: 7000 7001 7002 7003)
#
# For each seed: `causil record --env lqg --episodes 50 --sigma 1 --seed SEED` (the
# recordings the test's helper makes for its dataset seed SEED - 7000), each learner
# trained with no flags but `--linear` for the linear policy, and its action error
# against the optimal controller on 10 held-out episodes recorded with `--seed 999`. One
# line per policy class and seed; $CAUSIL overrides the binary (default
# target/release/causil). Files go to a temporary directory, removed at the end.
set -euo pipefail
causil=${CAUSIL:-target/release/causil}
[ -x "$causil" ] || { echo "no $causil: run cargo build --release first (or set CAUSIL)" >&2; exit 2; }
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(7000 7001 7002 7003)
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
record() { "$causil" record --env lqg --episodes "$1" --sigma 1 --seed "$2" -o "$3" >/dev/null; }
record 10 999 "$dir/test.mcap"
error() { # algo data [flags...]: the action error on the held-out episodes
  local algo=$1 data=$2; shift 2
  "$causil" train --algo "$algo" --data "$data" -o "$dir/p.policy" --force "$@" >/dev/null 2>&1
  "$causil" eval --policy "$dir/p.policy" --test "$dir/test.mcap" --episodes 1 --json 2>/dev/null |
    python3 -c 'import json, sys; print("%.4g" % json.load(sys.stdin)["action_error"][0]["mse"])'
}
for seed in "${seeds[@]}"; do
  record 50 "$seed" "$dir/d.mcap"
  for policy in linear mlp; do
    flags=()
    algos=(bc doubil residuil deepiv dfiv dmliv)
    if [ "$policy" = linear ]; then flags=(--linear); algos+=(2sls); fi
    line="$policy seed $seed:"
    for algo in "${algos[@]}"; do
      line+=" $algo $(error "$algo" "$dir/d.mcap" "${flags[@]}")"
    done
    echo "$line"
  done
done
