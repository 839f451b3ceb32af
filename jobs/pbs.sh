#!/bin/bash
# PBS/Torque job script for pmpar (mpi4py + parallel HDF5).
#
#   qsub -v DECK=jobs/wall_retrofit.toml,ARGS="--set lattice.spacing=5e-4" jobs/pbs.sh
#
#PBS -N pmpar
#PBS -l select=2:ncpus=64:mpiprocs=64
#PBS -l walltime=04:00:00
#PBS -j oe

set -euo pipefail
cd "$PBS_O_WORKDIR"
# module load openmpi/4.1 hdf5/1.12-parallel python/3.11     # site-specific
# source /path/to/pmpar/.venv/bin/activate

export NUMBA_NUM_THREADS=1
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
export NUMBA_CACHE_DIR=${TMPDIR:-/tmp}/numba-cache-${PBS_JOBID%%.*}

NP=$(wc -l < "$PBS_NODEFILE")
OUT=${PMPAR_OUT:-$PWD/$(basename "$DECK" .toml)-${PBS_JOBID%%.*}}
# ARGS is split on spaces on purpose (several --set options)
# shellcheck disable=SC2086
mpirun -n "$NP" --hostfile "$PBS_NODEFILE" --bind-to core pmpar run "$DECK" -o "$OUT" ${ARGS:-}
