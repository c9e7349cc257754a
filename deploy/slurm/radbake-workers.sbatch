#!/bin/bash
# radbake-workers.sbatch - radbake workers on the nodes Slurm allocates:
# one radbake-worker per node, each with the node's allocated cores, all
# working for a coordinator that runs elsewhere (a machine of the LAN or
# a Kubernetes pod). See deploy/README.md, "Slurm".
#
#   RADBAKE_SERVER=10.0.0.5:7733 sbatch --nodes=8 deploy/slurm/radbake-workers.sbatch
#
# Environment (sbatch passes the submitting shell's on):
#   RADBAKE_SERVER      the coordinator, HOST:PORT (required)
#   RADBAKE_TOKEN_FILE  the token, on a filesystem every node mounts
#                       (default: ~/.config/radbake/token; mode 600)
#   RADBAKE_WORKER      the worker binary (default: radbake-worker on PATH)
#
# The job's end (time limit, scancel) stops the workers with SIGTERM, on
# which they stop cleanly: the share one was computing is redone by the
# others. --signal asks for it a minute before the time limit, before
# Slurm's own SIGTERM and SIGKILL.
#SBATCH --job-name=radbake-workers
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=8
#SBATCH --time=08:00:00
#SBATCH --signal=TERM@60
#SBATCH --output=radbake-workers-%j.log
set -euo pipefail

if [ -z "${RADBAKE_SERVER:-}" ]; then
    echo "radbake-workers: set RADBAKE_SERVER=HOST:PORT (the coordinator) before sbatch" >&2
    exit 2
fi
token=${RADBAKE_TOKEN_FILE:-$HOME/.config/radbake/token}
if [ ! -r "$token" ]; then
    echo "radbake-workers: token file $token not readable (set RADBAKE_TOKEN_FILE)" >&2
    exit 2
fi
worker=${RADBAKE_WORKER:-radbake-worker}
nodes=${SLURM_JOB_NUM_NODES:?not inside a Slurm allocation (run with sbatch)}
# The worker would count every core of the node, not the job's share.
# srun does not take --cpus-per-task from sbatch in some Slurm versions
# (22.05 on): it is given again.
if [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then
    threads=$SLURM_CPUS_PER_TASK
    cpus=(--cpus-per-task="$threads")
else
    threads=0 # all cores: the job was given whole nodes
    cpus=()
fi

echo "radbake-workers: $nodes worker(s) of ${threads} thread(s) (0: all cores) for $RADBAKE_SERVER"
# srun forwards the job's SIGTERM to the workers.
exec srun --nodes="$nodes" --ntasks="$nodes" --ntasks-per-node=1 ${cpus[@]+"${cpus[@]}"} --kill-on-bad-exit=0 \
    "$worker" --server "$RADBAKE_SERVER" --token-file "$token" --threads "$threads"
