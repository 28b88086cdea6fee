#!/bin/bash
# Example SLURM job: the 1e8-point sweep across 4 nodes, one process (and one GPU) per node.
# jax.distributed.initialize() reads the coordinator, process count and id from SLURM's
# environment; each process evaluates chunks i, i+n, i+2n, ... into its own part
# (ATLAS.h5.p{i}of{n}.part, on the shared filesystem) and process 0 merges them at the end.
# --resume makes a requeued job continue where each process stopped.
#SBATCH --job-name=rtobjax-large
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-task=1
#SBATCH --cpus-per-task=8
#SBATCH --time=01:00:00
#SBATCH --requeue
#SBATCH --output=rtobjax-large-%j.log

set -euo pipefail
OUT=${SCRATCH:-$PWD}/large_1e8.h5
srun rtobjax sweep sweeps/large_1e8.toml -o "$OUT" --distributed --resume --quiet
rtobjax info "$OUT"
