#!/usr/bin/env bash
# Figure 6.2 on a Slurm cluster: one array task per shard of the runs, then one job
# that merges the shards and writes the figures and summary.
#
#   bash docs/slurm-reproduce.sh [REPRODUCE ARGS...]    # submits the array and the merge
#
# e.g. `bash docs/slurm-reproduce.sh --preset calibrated --seed 1`. Every task runs
# `affectrl reproduce --shard I/N` with the same arguments (so the same config.toml);
# the merge job runs after all tasks succeeded. A task that failed or was pre-empted is
# resumed by submitting it again (`sbatch --array=I docs/slurm-reproduce.sh ARGS...`):
# its folder keeps the runs it finished. Then merge by hand:
#   affectrl merge results/reproduce results/shards/shard-*
#
# Change the array size, CPUs and time to your cluster; `affectrl` must be on PATH
# (or set AFFECTRL=/path/to/affectrl).
#SBATCH --job-name=affectrl-reproduce
#SBATCH --array=0-7
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail

AFFECTRL=${AFFECTRL:-affectrl}
SHARDS=${AFFECTRL_SHARDS:-results/shards}
MERGED=${AFFECTRL_OUT:-results/reproduce}

if [[ -z "${SLURM_ARRAY_TASK_ID:-}" ]]; then
    # Not inside a task: submit the array, then the merge that waits for it.
    job=$(sbatch --parsable "$0" "$@")
    sbatch --dependency="afterok:${job%%;*}" --job-name=affectrl-merge \
        --output=slurm-%j-merge.out \
        --wrap "$AFFECTRL merge '$MERGED' '$SHARDS'/shard-*"
    echo "submitted array job $job and its merge into $MERGED"
    exit 0
fi

count=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX + 1))}
index=$SLURM_ARRAY_TASK_ID
exec "$AFFECTRL" reproduce "$@" \
    --shard "$index/$count" \
    --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$SHARDS/shard-$index"
