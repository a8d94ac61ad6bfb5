#!/usr/bin/env bash
# A Slurm job array running an excavlog campaign in 3 shards: sbatch slurm-campaign.sh
# Slurm gives each task SLURM_ARRAY_TASK_ID (0-2), SLURM_ARRAY_TASK_MIN and
# SLURM_ARRAY_TASK_COUNT; `--shard auto` reads them. A rerun of a failed task skips the
# logs it finished. Merge afterwards (e.g. sbatch --dependency=afterok:JOBID):
#   excavlog merge out/shard-* --out out/all
#SBATCH --job-name=excavlog-campaign
#SBATCH --array=0-2
#SBATCH --cpus-per-task=2
#SBATCH --output=campaign-%A_%a.log
set -euo pipefail
excavlog replay campaign logs/ \
    --controller-file variants.toml \
    --shard auto --quiet \
    --out "out/shard-${SLURM_ARRAY_TASK_ID}"
