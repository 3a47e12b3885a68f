#!/bin/bash
# Slurm array job: one `stablescore batch` shard per array task, all writing into one
# shared output folder (each pair's files are written atomically, `done.json` last).
#
#   sbatch --array=0-15 scripts/batch-slurm.sh manifest.json /shared/out
#
# The shard count is the array size (SLURM_ARRAY_TASK_COUNT); a task that is requeued or
# re-submitted skips the pairs it already finished. Afterwards, one unsharded pass
# (`stablescore batch manifest.json --out /shared/out`) finds every pair done, retries
# the failed ones and writes the combined OUT/batch_summary.json.
#SBATCH --job-name=stablescore-batch
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=stablescore-batch-%A_%a.log
set -euo pipefail
MANIFEST=${1:?usage: sbatch --array=0-N scripts/batch-slurm.sh MANIFEST OUT [extra batch options]}
OUT=${2:?output folder (shared file system)}
shift 2
: "${SLURM_ARRAY_TASK_ID:?run this with sbatch --array}"
N=${SLURM_ARRAY_TASK_COUNT:-$((SLURM_ARRAY_TASK_MAX - SLURM_ARRAY_TASK_MIN + 1))}
# One job per task, using the task's cores for the pipeline's own thread pool.
exec stablescore batch "$MANIFEST" --out "$OUT" \
  --shard "${SLURM_ARRAY_TASK_ID}/${N}" \
  --jobs 1 --threads-per-job "${SLURM_CPUS_PER_TASK:-1}" --quiet "$@"
