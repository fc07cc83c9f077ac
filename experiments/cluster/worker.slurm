#!/bin/bash
# Attach workers to a running coordinator from a Slurm cluster: one worker per task, each
# with the task's CPUs as job slots. Submit with
#   sbatch --export=ALL,DHA_CONNECT=tcp/coordinator.example.org:7447 experiments/cluster/worker.slurm
# Workers may be added or cancelled at any time: a cancelled worker gives its running jobs
# back (SIGTERM), a killed one has them re-queued after the grace period.
#SBATCH --job-name=dha-worker
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@120
set -euo pipefail
: "${DHA_CONNECT:?set DHA_CONNECT=tcp/HOST:7447}"
export DHA_DATA_DIR="${DHA_DATA_DIR:-$HOME/dha/data}"
# Credentials file with one `worker:PASSWORD` line (see users.txt.example).
CRED_ARGS=()
if [[ -f "$HOME/.dha/worker.cred" ]]; then CRED_ARGS=(--credentials "$HOME/.dha/worker.cred"); fi
exec srun dha worker \
  --slots "${SLURM_CPUS_PER_TASK:-1}" \
  --threads-per-job 1 \
  --worker-id "slurm-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID:-0}" \
  --spool "${TMPDIR:-/tmp}/dha-spool" \
  "${CRED_ARGS[@]}"
