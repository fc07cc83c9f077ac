#!/bin/bash
# Attach workers to a running coordinator from a Slurm cluster: one worker per task, each
# with the task's CPUs as job slots. Submit with
#   sbatch --export=ALL,DHA_CONNECT=tcp/coordinator.example.org:7447 experiments/cluster/worker.slurm
# Workers may be added, cancelled or preempted at any time: on SIGTERM (scancel, preemption,
# the time limit's --signal below) a worker checkpoints its running jobs, gives them back and
# exits within DHA_SHUTDOWN_GRACE seconds (keep it under the cluster's KillWait, 30 s unless
# configured); the next worker to take a job continues from its checkpoint. A killed worker's
# jobs are re-queued after the coordinator's grace period and resume from their newest periodic
# checkpoint. --requeue puts a preempted task back in the queue (PreemptMode=REQUEUE).
#SBATCH --job-name=dha-worker
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@120
#SBATCH --requeue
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
  --shutdown-grace-secs "${DHA_SHUTDOWN_GRACE:-20}" \
  "${CRED_ARGS[@]}"
