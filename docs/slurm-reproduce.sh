#!/usr/bin/env bash
# Figure 6.2 on a Slurm cluster: one array task per shard of the runs, then one job
# that merges the shards and writes the figures and summary.
#
#   bash docs/slurm-reproduce.sh [REPRODUCE ARGS...]    # submits the array and the merge
#
# e.g. `bash docs/slurm-reproduce.sh --preset calibrated --seed 1`. Task I of N runs
# `affectrl reproduce ARGS --shard I/N --threads C --out SHARDS/shard-I` (C = the task's
# CPUs), all with the same ARGS (so the same config.toml); the merge job runs when every
# task succeeded (it is cancelled if one fails) and writes OUT. Settings, from the
# environment at submission:
#   AFFECTRL_TASKS   N, the array size and the shard count (default 8)
#   AFFECTRL_CPUS    CPUs (threads) per task (default: this header's --cpus-per-task)
#   AFFECTRL_SHARDS  the shard folders' parent (default results/shards)
#   AFFECTRL_OUT     the merged results folder (default results/reproduce)
#   AFFECTRL         the binary (default `affectrl` on PATH)
# Relative paths are taken from the folder you submit from and passed on as absolute
# ones. Time limit, partition, account: sbatch's own SBATCH_TIMELIMIT, SBATCH_PARTITION,
# SBATCH_ACCOUNT, or edit the #SBATCH lines below.
#
# Resume: a task that failed or was pre-empted keeps the runs it finished in its folder.
# Either submit the same command again (every shard resumes, finished ones end at once,
# then a new merge job runs), or resubmit one index with the same settings and merge by
# hand:
#   sbatch --array=I docs/slurm-reproduce.sh ARGS...
#   affectrl merge results/reproduce results/shards/shard-*
#SBATCH --job-name=affectrl-reproduce
#SBATCH --array=0-7
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail

die() {
    echo "slurm-reproduce.sh: error: $*" >&2
    exit 2
}

# The shard count is a setting, not SLURM_ARRAY_TASK_COUNT: a task resubmitted alone
# (`--array=3`) sees a count of 1.
TASKS=${AFFECTRL_TASKS:-8}
[[ "$TASKS" =~ ^[1-9][0-9]*$ ]] || die "AFFECTRL_TASKS=$TASKS is not a number of tasks >= 1"
AFFECTRL=${AFFECTRL:-affectrl}
SHARDS=${AFFECTRL_SHARDS:-results/shards}
MERGED=${AFFECTRL_OUT:-results/reproduce}
for a in "$@"; do
    case "$a" in
    --shard | --shard=* | --out | --out=* | --threads | --threads=*)
        die "$a is set by this script (AFFECTRL_TASKS, AFFECTRL_SHARDS, AFFECTRL_CPUS); leave it out of the arguments"
        ;;
    esac
done

if [[ -z "${SLURM_ARRAY_TASK_ID:-}" ]]; then
    # Not inside a task: submit the array, then the merge that waits for it.
    command -v sbatch >/dev/null || die "sbatch not found: run this on a Slurm submit host"
    if [[ "$AFFECTRL" == */* ]]; then
        [[ -x "$AFFECTRL" ]] || die "AFFECTRL=$AFFECTRL is not an executable file"
        AFFECTRL=$(realpath "$AFFECTRL")
    else
        command -v "$AFFECTRL" >/dev/null || die "$AFFECTRL is not on PATH; set AFFECTRL=/path/to/affectrl"
    fi
    SHARDS=$(realpath -m "$SHARDS")
    MERGED=$(realpath -m "$MERGED")
    export AFFECTRL AFFECTRL_TASKS=$TASKS AFFECTRL_SHARDS=$SHARDS AFFECTRL_OUT=$MERGED
    cpus=()
    if [[ -n "${AFFECTRL_CPUS:-}" ]]; then
        [[ "$AFFECTRL_CPUS" =~ ^[1-9][0-9]*$ ]] || die "AFFECTRL_CPUS=$AFFECTRL_CPUS is not a number of CPUs >= 1"
        cpus=(--cpus-per-task="$AFFECTRL_CPUS")
    fi
    job=$(sbatch --parsable --array="0-$((TASKS - 1))" "${cpus[@]}" "$0" "$@")
    job=${job%%;*}
    # The shards by name (a glob would also take folders left from another sweep).
    merge=$(printf '%q ' "$AFFECTRL" merge "$MERGED")
    for ((i = 0; i < TASKS; i++)); do
        merge+=$(printf '%q ' "$SHARDS/shard-$i")
    done
    merge_job=$(sbatch --parsable --dependency="afterok:$job" --kill-on-invalid-dep=yes \
        --job-name=affectrl-merge --output=slurm-%j-merge.out --wrap "$merge")
    echo "submitted array job $job ($TASKS tasks, shards in $SHARDS) and merge job ${merge_job%%;*} (into $MERGED)"
    exit 0
fi

index=$SLURM_ARRAY_TASK_ID
((index < TASKS)) || die "array index $index is not below AFFECTRL_TASKS=$TASKS; resubmit with the AFFECTRL_TASKS of the first submission"
exec "$AFFECTRL" reproduce "$@" \
    --shard "$index/$TASKS" \
    --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$SHARDS/shard-$index"
