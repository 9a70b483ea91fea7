#!/bin/bash
# robocal over a whole archive as a Slurm job array: each task takes one shard.
# Submit: sbatch deploy/slurm/robocal-array.sbatch   (or --array=0-31 for 32 shards)
# robocal reads SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT itself: no --shard needed.
# The output is on shared storage; shards write disjoint files and lock only their shard.
#SBATCH --job-name=robocal
#SBATCH --array=0-15
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=/shared/robocal/logs/%x-%A_%a.log
set -euo pipefail
export ROBOCAL_ARCHIVE=/shared/sessions
export ROBOCAL_OUT=/shared/robocal/out
export RAYON_NUM_THREADS="${SLURM_CPUS_PER_TASK:-1}"
status=0
/opt/robocal/bin/robocal run /opt/robocal/configs/nightly.yaml --wait || status=$?
# 1: some sessions failed (see the failures table); the task itself did its work.
if [ "$status" -eq 1 ]; then exit 0; fi
exit "$status"
