#!/usr/bin/env bash
# SLURM array of bfc workers: each task runs one worker per allocated core.
#   sbatch --export=COORDINATOR=tcp/login-node:7447 deploy/slurm-workers.sh
#SBATCH --job-name=bfc-workers
#SBATCH --array=0-9
#SBATCH --cpus-per-task=8
#SBATCH --time=04:00:00
set -euo pipefail
: "${COORDINATOR:?set COORDINATOR=tcp/HOST:7447}"
source "${BFC_VENV:-$HOME/bfc/.venv}/bin/activate"
# --idle-exit frees the allocation when no coordinator has been reachable for 10 minutes.
exec bfc-worker --connect "$COORDINATOR" --procs "${SLURM_CPUS_PER_TASK:-1}" --idle-exit 600
