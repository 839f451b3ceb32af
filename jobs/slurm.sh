#!/bin/bash
# Slurm job script for pmpar (mpi4py + parallel HDF5).
#
#   sbatch jobs/slurm.sh jobs/wall_retrofit.toml --set lattice.spacing=5e-4
#
# One MPI rank per core, one numba thread per rank. pmpar refuses to start if
# the launcher started N independent copies of a 1-rank job (an MPI built
# without Slurm/PMI support under srun does that silently).
#SBATCH --job-name=pmpar
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=64
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --output=pmpar-%j.log

set -euo pipefail
# module load openmpi/4.1 hdf5/1.12-parallel python/3.11     # site-specific
# source /path/to/pmpar/.venv/bin/activate                   # built with `make env`

export NUMBA_NUM_THREADS=1        # ranks, not threads, use the cores
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
# numba's cache: pmpar compiles on rank 0 first, the other ranks then load it;
# a node-local or per-job directory avoids a shared-file-system cache storm.
export NUMBA_CACHE_DIR=${SLURM_TMPDIR:-${TMPDIR:-/tmp}}/numba-cache-$SLURM_JOB_ID

DECK=${1:?usage: sbatch jobs/slurm.sh DECK [pmpar run options]}
shift
OUT=${PMPAR_OUT:-$PWD/$(basename "$DECK" .toml)-$SLURM_JOB_ID}

# srun variant (needs an MPI with Slurm PMI/PMIx support):
srun --mpi=pmix pmpar run "$DECK" -o "$OUT" "$@"
# mpirun variant (Open MPI built with Slurm support picks up the allocation):
# mpirun -n "$SLURM_NTASKS" --bind-to core pmpar run "$DECK" -o "$OUT" "$@"
