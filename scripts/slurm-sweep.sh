#!/usr/bin/env bash
# Runs a causil sweep as a SLURM job array, one shard per task, and a merge job that joins
# the shards. Usage, from the project root on the cluster's login node:
#
#   scripts/slurm-sweep.sh [--time T] [--mem M] [--partition P] [--work-dir DIR] \
#     SHARDS RESULTS [sweep flags ...]
#   e.g. scripts/slurm-sweep.sh --time 4:00:00 8 results/ant.jsonl --env ant --seeds 4
#
# Task i runs `causil sweep --shard i/SHARDS --results RESULTS.shard-i --work-dir
# DIR/shard-i` (DIR: RESULTS without .jsonl, then -work), one core and one torch thread.
# A sweep is resumable: a task stopped by its time limit keeps every finished cell, and
# submitting the same command again runs only the missing ones. The merge job runs when
# every task has ended, however it ended: it joins the shards' rows into RESULTS, reports
# each shard's missing cells and the command that resubmits them (then it fails), or,
# with none missing, draws the figures. --time, --mem and --partition go to sbatch for
# every task; other SLURM options go in SBATCH_* environment variables. The job scripts
# are kept in logs/, beside the jobs' output.
set -euo pipefail
usage() { sed -n '2,17p' "$0" >&2; exit 2; }
sbatch_opts=() work=
while [ $# -gt 0 ]; do
  case $1 in
    --time|--mem|--partition)
      [ $# -ge 2 ] || usage
      sbatch_opts+=("$1=$2"); shift 2 ;;
    --time=*|--mem=*|--partition=*) sbatch_opts+=("$1"); shift ;;
    --work-dir)
      [ $# -ge 2 ] || usage
      work=$2; shift 2 ;;
    --work-dir=*) work=${1#--work-dir=}; shift ;;
    -h|--help) usage ;;
    *) break ;;
  esac
done
[ $# -ge 2 ] || usage
shards=$1 results=$2
shift 2
case $shards in
  ''|*[!0-9]*|0*) echo "SHARDS must be a whole number of at least 1, got '$shards'" >&2; exit 2 ;;
esac
for flag in "$@"; do
  case $flag in
    --shard|--shard=*|--results|--results=*|--work-dir|--work-dir=*|--threads|--threads=*)
      echo "$flag is set per shard by this script (give --work-dir before SHARDS)" >&2; exit 2 ;;
  esac
done
work=${work:-${results%.jsonl}-work}
causil=${CAUSIL:-target/release/causil}
[ -x "$causil" ] || { echo "no causil binary at $causil (cargo build --release, or set CAUSIL)" >&2; exit 1; }
causil=$(cd "$(dirname "$causil")" && pwd)/$(basename "$causil")
mkdir -p "$(dirname "$results")" logs
stamp=$(date +%Y%m%d-%H%M%S)-$$
sweep_flags=$(printf ' %q' "$@")
q() { printf '%q' "$1"; }

task_script=logs/causil-sweep-$stamp.sh
cat > "$task_script" <<EOF
#!/usr/bin/env bash
set -euo pipefail
i=\$SLURM_ARRAY_TASK_ID
exec $(q "$causil") sweep --shard "\$i/$shards" --results $(q "$results").shard-"\$i" \\
  --work-dir $(q "$work")/shard-"\$i" --threads 1$sweep_flags
EOF

resubmit=$(printf '%q ' "$0" "${sbatch_opts[@]}" --work-dir "$work" "$shards" "$results" "$@")
merge_script=logs/causil-merge-$stamp.sh
cat > "$merge_script" <<EOF
#!/usr/bin/env bash
set -uo pipefail
causil=$(q "$causil")
inputs=() missing=0
for i in \$(seq 0 $((shards - 1))); do
  shard=$(q "$results").shard-\$i
  [ -f "\$shard" ] && inputs+=("\$shard")
  plan=\$("\$causil" sweep --plan --shard "\$i/$shards" --results "\$shard" \\
    --work-dir $(q "$work")/shard-"\$i"$sweep_flags) || { echo "shard \$i: no plan" >&2; missing=1; continue; }
  echo "shard \$i: \$plan"
  left=\${plan##*; }
  [ "\${left%% *}" = 0 ] || missing=1
done
if [ \${#inputs[@]} -gt 0 ]; then
  "\$causil" sweep merge "\${inputs[@]}" -o $(q "$results") --force || exit 1
fi
if [ \$missing != 0 ]; then
  echo "cells are missing (a task stopped early, by its time limit or a failure: see logs/sweep-*.log);" >&2
  echo "resubmit, which runs only the missing cells:" >&2
  echo "  $resubmit" >&2
  exit 1
fi
"\$causil" plot --results $(q "$results") -o $(q "${results%.jsonl}-figures") --force
EOF
chmod +x "$task_script" "$merge_script"

array=$(sbatch --parsable --array=0-$((shards - 1)) --cpus-per-task=1 "${sbatch_opts[@]}" \
  --job-name=causil-sweep --output=logs/sweep-%A-%a.log "$task_script")
merge=$(sbatch --parsable --dependency=afterany:"$array" "${sbatch_opts[@]}" \
  --job-name=causil-merge --output=logs/merge-%j.log "$merge_script")
echo "submitted the sweep array $array ($shards shards) and the merge job $merge ($task_script, $merge_script)"
