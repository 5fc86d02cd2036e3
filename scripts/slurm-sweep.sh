#!/usr/bin/env bash
# Runs a causil sweep as a SLURM job array, one shard per task, and a dependent job that
# joins the shards. Usage, from the project root on the cluster's login node:
#
#   scripts/slurm-sweep.sh SHARDS RESULTS [sweep flags ...]
#   e.g. scripts/slurm-sweep.sh 8 results/ant.jsonl --env ant --sizes 10 20 30 40 50 --seeds 4
#
# Each task runs `causil sweep --shard $SLURM_ARRAY_TASK_ID/SHARDS --results
# RESULTS.shard-<i>` (resumable: resubmitting reruns only the missing cells; a task killed
# by its time limit keeps every finished cell), one core and one torch thread per task;
# the merge job runs after all of them succeed and writes RESULTS. Extra SLURM options go
# in SBATCH_* environment variables (e.g. SBATCH_PARTITION, SBATCH_TIMELIMIT).
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,12p' "$0" >&2
  exit 2
fi
shards=$1 results=$2
shift 2
causil=${CAUSIL:-target/release/causil}
[ -x "$causil" ] || { echo "no causil binary at $causil (cargo build --release, or set CAUSIL)" >&2; exit 1; }
mkdir -p "$(dirname "$results")" logs
array=$(sbatch --parsable --array=0-$((shards - 1)) --cpus-per-task=1 \
  --job-name=causil-sweep --output=logs/sweep-%A-%a.log \
  --wrap="$causil sweep --shard \$SLURM_ARRAY_TASK_ID/$shards --results $results.shard-\$SLURM_ARRAY_TASK_ID --threads 1 $*")
inputs=$(for i in $(seq 0 $((shards - 1))); do printf '%s ' "$results.shard-$i"; done)
merge=$(sbatch --parsable --dependency=afterok:"$array" --job-name=causil-merge \
  --output=logs/merge-%j.log \
  --wrap="$causil sweep merge $inputs -o $results --force && $causil plot --results $results -o ${results%.jsonl}-figures --force")
echo "submitted the sweep array $array ($shards shards) and the merge job $merge"
