#!/usr/bin/env bash
# Set up everything pmpar needs, idempotently:
#   1. Open MPI and parallel HDF5 from Debian packages (only if missing),
#   2. a virtual environment .venv with numpy, numba, mpi4py, pytest,
#   3. h5py built against the MPI HDF5, from a wheel cached outside the checkout,
#   4. pmpar itself (editable) with the rest of its dependencies from pyproject.toml
#      (matplotlib, gsd, imageio-ffmpeg; the test extra: pytest, ruff, meshio, vtk, ovito),
#   5. a check that h5py really has MPI (fails loudly otherwise).
#
# Environment:
#   PMPAR_VENV         virtual environment directory (default: .venv)
#   PMPAR_WHEEL_CACHE  where the built h5py wheel is kept
#                      (default: ${XDG_CACHE_HOME:-$HOME/.cache}/pmpar/wheels)
#   PMPAR_NO_APT=1     never call apt-get (cluster installs: load modules instead)
#   PYTHON             interpreter used to create the venv (default: python3)
set -euo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
venv=${PMPAR_VENV:-.venv}
cache=${PMPAR_WHEEL_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/pmpar/wheels}
py=${PYTHON:-python3}

say() { printf '[pmpar env] %s\n' "$*"; }
die() { printf '[pmpar env] error: %s\n' "$*" >&2; exit 1; }

# --- 1. system packages ------------------------------------------------------
need_apt=0
command -v mpicc >/dev/null 2>&1 || need_apt=1
command -v mpirun >/dev/null 2>&1 || need_apt=1
command -v pkg-config >/dev/null 2>&1 || need_apt=1
if command -v pkg-config >/dev/null 2>&1; then
  pkg-config --exists hdf5-openmpi 2>/dev/null || [ -n "${HDF5_DIR:-}" ] || need_apt=1
fi
if [ "$need_apt" = 1 ]; then
  [ "${PMPAR_NO_APT:-0}" = 1 ] && die "MPI compiler, mpirun or MPI-enabled HDF5 not found and PMPAR_NO_APT=1; load your site's MPI and parallel HDF5 modules (see README)"
  command -v apt-get >/dev/null 2>&1 || die "no apt-get: install Open MPI and parallel HDF5 yourself (see README, 'Cluster install')"
  SUDO=""
  [ "$(id -u)" = 0 ] || SUDO="sudo"
  say "installing Open MPI and parallel HDF5 from Debian packages"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
    openmpi-bin libopenmpi-dev libhdf5-openmpi-dev pkg-config >/dev/null
fi

# --- 2. virtual environment --------------------------------------------------
if [ ! -x "$venv/bin/python" ]; then
  say "creating virtual environment $venv"
  "$py" -m venv "$venv"
fi
vpy="$venv/bin/python"
pipq() { "$vpy" -m pip install -q --disable-pip-version-check "$@"; }

stamp="$venv/.pmpar-env"
want="$(sha1sum pyproject.toml tools/bootstrap.sh | sha1sum | cut -c1-16)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && \
   "$vpy" -c 'import h5py, sys; sys.exit(0 if h5py.get_config().mpi else 1)' 2>/dev/null; then
  say "environment up to date ($venv)"
  exit 0
fi

say "installing Python build and run dependencies"
pipq --upgrade pip "setuptools>=77" wheel
pipq "cython>=3" pkgconfig "numpy>=1.26" "mpi4py>=4" "numba>=0.60"

# --- 3. h5py against MPI HDF5, cached wheel ----------------------------------
if ! "$vpy" -c 'import h5py, sys; sys.exit(0 if h5py.get_config().mpi else 1)' 2>/dev/null; then
  mkdir -p "$cache"
  # The wheel depends on the interpreter, the numpy ABI, mpi4py and the HDF5
  # library it was built against: key the cache directory by all of them.
  hdf5v=$(pkg-config --modversion hdf5-openmpi 2>/dev/null || echo "${HDF5_DIR:-unknown}")
  key=$("$vpy" -c 'import sys, numpy, mpi4py; v = sys.version_info; print("py%d%d-np%s-mpi4py%s" % (v[0], v[1], numpy.__version__.split(".")[0], mpi4py.__version__))')
  key="$key-hdf5_$(echo "$hdf5v" | tr '/ ' '__')-$(uname -m)"
  wdir="$cache/$key"
  whl=$(ls "$wdir"/h5py-*.whl 2>/dev/null | head -n1 || true)
  if [ -z "$whl" ]; then
    say "building h5py against MPI HDF5 (takes a few minutes; cached in $wdir)"
    mkdir -p "$wdir.tmp"
    export CC=${CC:-mpicc} HDF5_MPI=ON
    [ -n "${HDF5_DIR:-}" ] || export HDF5_PKGCONFIG_NAME=hdf5-openmpi
    "$vpy" -m pip wheel -q --disable-pip-version-check --no-binary=h5py \
      --no-build-isolation --no-deps -w "$wdir.tmp" h5py
    rm -rf "$wdir" && mv "$wdir.tmp" "$wdir"
    whl=$(ls "$wdir"/h5py-*.whl | head -n1)
  else
    say "using cached h5py wheel $whl"
  fi
  pipq --no-deps --force-reinstall "$whl"
fi

# --- 4. pmpar itself ---------------------------------------------------------
say "installing pmpar (editable) and test tools"
pipq --no-build-isolation -e ".[test]"

# --- 5. check ----------------------------------------------------------------
"$vpy" - <<'PY' || die "h5py in $venv is not built with MPI: parallel output would be impossible"
import sys
import h5py
from mpi4py import MPI
import numba  # noqa: F401
if not h5py.get_config().mpi:
    sys.exit(1)
print(f"[pmpar env] h5py {h5py.__version__} (HDF5 {h5py.version.hdf5_version}, MPI: yes), "
      f"mpi4py with {MPI.Get_library_version().splitlines()[0].strip()}")
PY
echo "$want" > "$stamp"
say "environment ready: $venv"
