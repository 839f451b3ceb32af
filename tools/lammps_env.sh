#!/usr/bin/env bash
# A separate virtual environment with LAMMPS (BPM package) and MPICH, for
# scaling/bench_lammps.py, idempotently:
#   1. a venv (default ~/.cache/pmpar/lammps-venv) with the PyPI wheels
#      `lammps` and `mpich`,
#   2. a check that this LAMMPS has the BPM package and runs under MPICH's
#      mpiexec,
#   3. the venv's python path as the last line of stdout.
#
# Never install these into pmpar's .venv: the `mpich` wheel ships its own
# libmpi/mpiexec, and pmpar's mpi4py and h5py are built against Debian's
# Open MPI. The two MPIs only meet in bench_lammps.py, each in its own
# subprocess (mpirun for pmpar, this venv's mpiexec for LAMMPS).
#
# What the wheels provide (lammps 2025.7.22.x, mpich 5.0.x):
#   <venv>/bin/mpiexec (hydra), <venv>/lib/libmpi.so.12,
#   <venv>/lib/python3.X/site-packages/lammps/lmp     the real executable
#   <venv>/bin/lmp                                    a Python wrapper that sets
#                                                     LD_LIBRARY_PATH and runs it
#
# Environment:
#   PMPAR_LAMMPS_VENV  venv directory (default: ${XDG_CACHE_HOME:-$HOME/.cache}/pmpar/lammps-venv)
#   PYTHON             interpreter used to create the venv (default: python3)
set -euo pipefail

venv=${PMPAR_LAMMPS_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/pmpar/lammps-venv}
py=${PYTHON:-python3}

say() { printf '[lammps env] %s\n' "$*" >&2; }
die() { printf '[lammps env] error: %s\n' "$*" >&2; exit 1; }

if [ ! -x "$venv/bin/python" ]; then
  say "creating virtual environment $venv"
  mkdir -p "$(dirname "$venv")"
  "$py" -m venv "$venv"
fi
vpy="$venv/bin/python"

# (the mpich wheel has no Python module: look for its mpiexec and libmpi)
if ! "$vpy" -c 'import lammps' 2>/dev/null || [ ! -x "$venv/bin/mpiexec" ] || \
   [ ! -e "$venv/lib/libmpi.so.12" ]; then
  say "installing lammps and mpich from PyPI"
  "$vpy" -m pip install -q --disable-pip-version-check lammps mpich
fi

lmp=$("$vpy" - <<'PY'
import importlib.util, os
print(os.path.join(os.path.dirname(importlib.util.find_spec("lammps").origin), "lmp"))
PY
)
[ -x "$lmp" ] || die "no LAMMPS executable at $lmp"

# 2. BPM package and a 1-rank run under this venv's mpiexec
help=$(LD_LIBRARY_PATH="$venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" OMP_NUM_THREADS=1 \
       "$venv/bin/mpiexec" -n 1 "$lmp" -h) || die "$lmp -h failed under $venv/bin/mpiexec"
version=$(printf '%s\n' "$help" | sed -n 's/^Large-scale Atomic[^-]*- //p' | head -n1)
printf '%s\n' "$help" | sed -n '/^Installed packages:/,/^List of individual style options/p' \
  | grep -qw BPM || die "this LAMMPS build has no BPM package"
mpi=$(printf '%s\n' "$help" | grep -m1 'MPICH Version' | tr -s ' ' || true)
say "LAMMPS ${version:-?} with BPM, ${mpi:-MPI ?}"
say "lmp: $lmp"
say "mpiexec: $venv/bin/mpiexec (needs LD_LIBRARY_PATH=$venv/lib)"
echo "$vpy"
