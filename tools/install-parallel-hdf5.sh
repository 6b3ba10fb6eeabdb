#!/usr/bin/env bash
# Build a Python venv with MPI-parallel HDF5 (h5py driver="mpio") for hpc_mca.
#
#   tools/install-parallel-hdf5.sh [VENV_DIR]        (default: .venv-mpio in the repo root)
#
# * Debian packages: libhdf5-mpich-dev, libmpich-dev, mpich, pkg-config (needs root, apt).
# * mpi4py and h5py are compiled from source against Debian's MPICH and HDF5-mpich, so in this
#   venv use Debian's launcher `mpiexec.mpich`, NOT the `mpiexec` of the `mpich` PyPI wheel
#   (the wheel is deliberately not installed here: two MPI libraries in one process clash).
# * Idempotent and cacheable: if VENV_DIR already imports h5py with MPI support and mpi4py,
#   only the project itself is reinstalled (seconds instead of ~3-6 minutes of compiling).
#
# Exit codes: 0 ok; 1 failure (a message says which step, e.g. no network for apt/pip).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${1:-$ROOT/.venv-mpio}"
PY="${PYTHON:-python3}"
T0=$(date +%s)

say() { echo "[install-parallel-hdf5] $*"; }
die() { echo "[install-parallel-hdf5] ERROR: $*" >&2; exit 1; }
step() {  # step "description" command... : run, time it, and name the step on failure
    local what="$1"; shift
    local t=$(date +%s)
    say "$what"
    "$@" || die "$what failed (exit $?) - no network to the package registries, or a build error above"
    say "  ... done in $(( $(date +%s) - t )) s"
}

venv_is_ready() {
    [ -x "$VENV/bin/python" ] && "$VENV/bin/python" - <<'EOF' >/dev/null 2>&1
import h5py, mpi4py
assert h5py.get_config().mpi
EOF
}

install_pure_deps() {
    # pure-Python dependencies added after the venv was first built (a cached venv gets them
    # too); --no-deps keeps the source-built mpi4py and h5py in place
    step "install pure-Python dependencies (numba-mpi psutil)" \
        "$VENV/bin/python" -m pip install -q --no-deps "numba-mpi>=1.1,<2" psutil
}

install_project() {
    # from a staged copy, so that setuptools' build/ and *.egg-info stay out of the work tree
    local stage
    stage="$(mktemp -d)"
    cp -r "$ROOT/pyproject.toml" "$ROOT/README.md" "$ROOT/hpc_mca" "$stage/"
    step "install hpc_mca itself (--no-deps) from $ROOT" \
        "$VENV/bin/python" -m pip install -q --no-deps --force-reinstall "$stage"
    rm -rf "$stage"
}

if venv_is_ready; then
    say "$VENV already has h5py with MPI and mpi4py: reinstalling only the project"
    install_pure_deps
    install_project
    say "ready in $(( $(date +%s) - T0 )) s; use: $VENV/bin/python, launcher mpiexec.mpich"
    exit 0
fi

APT_PKGS="libhdf5-mpich-dev libmpich-dev mpich pkg-config"
if command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    step "apt-get update" $SUDO apt-get update -q
    step "apt-get install $APT_PKGS" \
        env DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $APT_PKGS
else
    say "no apt-get: assuming $APT_PKGS (or equivalents) are installed"
fi
command -v mpicc.mpich >/dev/null || die "mpicc.mpich not found after installing $APT_PKGS"
pkg-config --exists hdf5-mpich || die "pkg-config cannot find hdf5-mpich (libhdf5-mpich-dev)"
say "HDF5-mpich $(pkg-config --modversion hdf5-mpich), $(mpichversion 2>/dev/null | head -1 || echo MPICH)"

if [ -d "$VENV" ]; then
    say "$VENV exists but lacks a working parallel h5py: recreating it"
    rm -rf "$VENV"
fi
step "create venv $VENV with $($PY --version 2>&1)" "$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install -q)
step "upgrade pip setuptools wheel" "${PIP[@]}" --upgrade pip setuptools wheel
step "install build requirements numpy Cython pkgconfig" "${PIP[@]}" numpy Cython pkgconfig
step "build mpi4py from source against Debian MPICH (MPICC=mpicc.mpich)" \
    env MPICC=mpicc.mpich "${PIP[@]}" --no-binary=mpi4py --no-build-isolation mpi4py
step "build h5py from source against HDF5-mpich (HDF5_MPI=ON)" \
    env CC=mpicc.mpich HDF5_MPI=ON HDF5_PKGCONFIG_NAME=hdf5-mpich \
    "${PIP[@]}" --no-binary=h5py --no-build-isolation h5py
step "install the other dependencies (numba netCDF4 xarray scipy pytest pytest-timeout)" \
    "${PIP[@]}" numba netCDF4 xarray scipy pytest pytest-timeout
venv_is_ready || die "the new venv still cannot import h5py with MPI support"
install_pure_deps
install_project
"$VENV/bin/python" -c "import h5py, mpi4py; from mpi4py import MPI; \
print('[install-parallel-hdf5] h5py', h5py.version.version, 'HDF5', h5py.version.hdf5_version, \
'mpi', h5py.get_config().mpi, '| mpi4py', mpi4py.__version__, MPI.Get_library_version().splitlines()[0])"
say "ready in $(( $(date +%s) - T0 )) s; use: $VENV/bin/python, launcher mpiexec.mpich"
