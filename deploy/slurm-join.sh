#!/usr/bin/env bash
# SLURM array of joined coordinator processes: each task leases runs and computes them on its
# allocated cores (critics, CEM and rollouts), sending every row back to the first coordinator.
#   sbatch --export=COORDINATOR=tcp/login-node:7447 deploy/slurm-join.sh
#SBATCH --job-name=bfc-join
#SBATCH --array=0-9
#SBATCH --cpus-per-task=32
#SBATCH --time=04:00:00
set -euo pipefail
: "${COORDINATOR:?set COORDINATOR=tcp/HOST:7447}"
source "${BFC_VENV:-$HOME/bfc/.venv}/bin/activate"
CORES="${SLURM_CPUS_PER_TASK:-1}"
# One coordinator process per 6 cores (a process's loop holds the GIL for about 1 ms of every
# 8 ms of CPU a generation takes), each with its share of apply and rollout threads.
PROCS=$(( (CORES + 5) / 6 ))
SHARE=$(( CORES / PROCS > 0 ? CORES / PROCS : 1 ))
for _ in $(seq "$PROCS"); do
    bfc-coordinator join --connect "$COORDINATOR" --apply-threads "$SHARE" --workers "$SHARE" \
        --quiet &
done
wait
