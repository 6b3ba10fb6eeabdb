#!/usr/bin/env bash
# Checkpoint tests with MPI-parallel HDF5 (h5py driver="mpio"), for the CI script.
#
#   tools/ci-mpio.sh            (environment: HPC_MCA_CACHE, default $HOME/.cache/hpc_mca)
#
# 1. builds (or reuses) the parallel-HDF5 venv $HPC_MCA_CACHE/venv-mpio with
#    tools/install-parallel-hdf5.sh (first build ~6 min on 2 cores, then seconds);
# 2. runs tests/test_checkpoint_io.py with that venv's python. HPC_MCA_MPIEXEC=mpiexec.mpich
#    tells the tests to launch with Debian's MPICH (the one mpi4py and h5py were built
#    against) and HPC_MCA_REQUIRE_MPIO=1 makes a missing mpio path a failure, not a skip.
# Exit code: pytest's, or 1 if the venv cannot be built (e.g. no network to apt or PyPI).
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CACHE="${HPC_MCA_CACHE:-$HOME/.cache/hpc_mca}"
VENV="$CACHE/venv-mpio"
T0=$(date +%s)

echo "== ci-mpio: parallel-HDF5 venv in $VENV"
mkdir -p "$CACHE" || { echo "ci-mpio: ERROR: cannot create cache dir $CACHE" >&2; exit 1; }
if ! bash "$ROOT/tools/install-parallel-hdf5.sh" "$VENV"; then
    echo "ci-mpio: ERROR: could not build the parallel-HDF5 venv (apt-get or pip failed:" \
         "no network to the package registries, or a compile error above)" >&2
    exit 1
fi
T1=$(date +%s)

echo "== ci-mpio: checkpoint I/O and restart tests with $VENV/bin/python"
cd "$ROOT" || exit 1
HPC_MCA_MPIEXEC="${HPC_MCA_MPIEXEC:-mpiexec.mpich}" HPC_MCA_REQUIRE_MPIO=1 \
    PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" \
    "$VENV/bin/python" -m pytest -q -rs -p no:cacheprovider tests/test_checkpoint_io.py \
    tests/test_restart.py
rc=$?
echo "== ci-mpio: venv $((T1 - T0)) s, tests $(( $(date +%s) - T1 )) s, exit $rc"
if [ "$rc" -eq 5 ]; then
    echo "ci-mpio: pytest collected no tests - failing" >&2
    exit 1
fi
exit "$rc"
