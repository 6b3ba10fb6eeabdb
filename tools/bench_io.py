#!/usr/bin/env python3
"""Checkpoint write/read throughput (hpc_mca.io.checkpoint) on 1 and 2 MPI ranks.

State: N automata rows of F float64 fields (default 10^6 x 32, 256 MB; each rank holds a
contiguous range of gids, as strips would) and the zones of an NX x NY grid with 19 float64
fields (default 1000 x 1000, 152 MB; distributed by columns, cyclic-wrapped by 3 columns).

For each rank count and method (gather; mpio if h5py has parallel HDF5), REPEATS times:
  write   write_checkpoint (exchange + write + checksum pass + fsync + rename)
  read    read_checkpoint(verify=False), every rank reading its own rows
  verify  verify_checkpoint on rank 0 (one full checksum pass)
Throughput = dataset bytes / wall seconds (slowest rank), MB = 10^6 bytes; the table gives
the median with the min-max range. Reads come from the page cache (the file was just
written) unless --drop-caches works (root, and a kernel that allows it).

    python tools/bench_io.py                        # default venv: gather
    /work/venv-mpio/bin/python tools/bench_io.py    # parallel HDF5: gather and mpio
    options: --rows --fields --grid NXxNY --ranks 1,2 --repeats 3 --dir DIR --mpiexec EXE
"""
import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from hpc_mca.io import checkpoint as ck  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=float, default=1e6, help="automata rows (default 1e6)")
    p.add_argument("--fields", type=int, default=32, help="float64 fields per automaton")
    p.add_argument("--grid", default="1000x1000", help="zones NXxNY (19 float64 each)")
    p.add_argument("--ranks", default="1,2", help="rank counts, comma separated")
    p.add_argument("--methods", default=None, help="default: gather, plus mpio if available")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--dir", default=None, help="scratch directory (default: a temp dir)")
    p.add_argument("--mpiexec", default=None,
                   help="launcher (default: $HPC_MCA_MPIEXEC, else mpiexec next to python)")
    p.add_argument("--drop-caches", action="store_true",
                   help="echo 3 > /proc/sys/vm/drop_caches before each read (root)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


# ---------------------------------------------------------------------------------------
# worker: runs under mpiexec
# ---------------------------------------------------------------------------------------
def local_state(args, nranks, rank):
    """This rank's rows of the benchmark state (values are cheap, deterministic, distinct)."""
    n_auto = int(args.rows)
    nx, ny = (int(v) for v in args.grid.lower().split("x"))
    lo, hi = (n_auto * rank) // nranks, (n_auto * (rank + 1)) // nranks
    gids = np.arange(lo, hi, dtype=np.int64)
    auto = gids[:, None] + np.arange(args.fields) * 1e-3
    clo, chi = (nx * rank) // nranks, (nx * (rank + 1)) // nranks
    cols = (np.arange(clo, chi, dtype=np.int64) - 3) % nx            # wraps the seam
    zones = np.empty((len(cols), ny, 19))
    zones[...] = cols[:, None, None] + np.arange(19) * 1e-2
    return {"mca/automata": ck.Distributed((n_auto, args.fields), gids, auto),
            "grid/part0/zones": ck.Distributed((nx, ny, 19), cols, zones)}


def _drop_caches():
    try:
        with open("/proc/sys/vm/drop_caches", "w") as f:
            f.write("3\n")
        return True
    except OSError:
        return False


def worker(args):
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    state = local_state(args, comm.size, comm.rank)
    select = {name: d.rows for name, d in state.items()}
    nbytes = sum(int(np.prod(d.global_shape)) * 8 for d in state.values())
    results = {}
    for method in args.methods.split(","):
        path = os.path.join(args.dir, f"bench_{method}_{comm.size}.h5")
        times = {"write": [], "read": [], "verify": [], "data": [], "seal": []}
        for _ in range(args.repeats):
            comm.Barrier()
            t0 = MPI.Wtime()
            stats = ck.write_checkpoint(path, comm, {"step": 1}, state, method=method)
            times["write"].append(comm.allreduce(MPI.Wtime() - t0, op=MPI.MAX))
            times["data"].append(stats["seconds_data"])
            times["seal"].append(stats["seconds_seal"])
            dropped = _drop_caches() if (args.drop_caches and comm.rank == 0) else False
            comm.Barrier()
            t0 = MPI.Wtime()
            ck.read_checkpoint(path, comm, select=select, verify=False)
            times["read"].append(comm.allreduce(MPI.Wtime() - t0, op=MPI.MAX))
            if comm.rank == 0:
                t0 = MPI.Wtime()
                ck.verify_checkpoint(path)
                times["verify"].append(MPI.Wtime() - t0)
            comm.Barrier()
        results[method] = dict(times, dropped=comm.bcast(dropped))
        if comm.rank == 0:
            os.unlink(path)
    if comm.rank == 0:
        print("RESULT " + json.dumps({"nranks": comm.size, "bytes": nbytes,
                                      "methods": results}), flush=True)


# ---------------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------------
def _launcher(args):
    if args.mpiexec:
        return args.mpiexec
    if os.environ.get("HPC_MCA_MPIEXEC"):
        return os.environ["HPC_MCA_MPIEXEC"]
    here = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return here if os.path.exists(here) else "mpiexec"


def run_ranks(args, nranks):
    cmd = [_launcher(args), "-n", str(nranks), sys.executable, os.path.abspath(__file__),
           "--worker", "--rows", str(args.rows), "--fields", str(args.fields), "--grid",
           args.grid, "--methods", args.methods, "--repeats", str(args.repeats), "--dir",
           args.dir] + (["--drop-caches"] if args.drop_caches else [])
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        sys.exit(f"benchmark on {nranks} ranks failed:\n{res.stdout}\n{res.stderr}")
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def _rate(nbytes, seconds):
    rates = sorted(nbytes / 1e6 / s for s in seconds)
    return f"{statistics.median(rates):7.0f} ({rates[0]:.0f}-{rates[-1]:.0f})"


def report(args, results):
    nbytes = results[0]["bytes"]
    print(f"checkpoint I/O: {int(args.rows)} automata x {args.fields} f64 + {args.grid} zones "
          f"x 19 f64 = {nbytes / 1e6:.1f} MB; h5py mpio: {ck.hdf5_has_mpi()}; "
          f"MB/s = 1e6 B/s, median of {args.repeats} (min-max)")
    print(f"{'ranks':>5} {'method':>7} {'write MB/s':>20} {'(data s':>8} {'seal s)':>7} "
          f"{'read MB/s':>20} {'verify MB/s':>20}")
    for res in results:
        for method, t in res["methods"].items():
            print(f"{res['nranks']:>5} {method:>7} {_rate(nbytes, t['write']):>20} "
                  f"{statistics.median(t['data']):8.2f} {statistics.median(t['seal']):7.2f} "
                  f"{_rate(nbytes, t['read']):>20} {_rate(nbytes, t['verify']):>20}"
                  + ("" if t["dropped"] or not args.drop_caches else "  (caches not dropped)"))
    print("write = exchange + write + checksum read-back + fsync + rename; seal = checksum "
          "read-back + fsync + rename; read = verify=False, each rank its rows; verify = "
          "rank-0 checksum pass" + ("" if args.drop_caches else "; reads from page cache"))


def main(argv=None):
    args = parse_args(argv)
    if args.worker:
        return worker(args)
    if args.methods is None:
        args.methods = "gather,mpio" if ck.hdf5_has_mpi() else "gather"
    print("command: " + " ".join(shlex.quote(a) for a in [sys.executable] + sys.argv))
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="bench_io_") as scratch:
        args.dir = scratch
        t0 = time.perf_counter()
        results = [run_ranks(args, int(n)) for n in args.ranks.split(",")]
    report(args, results)
    print(f"(benchmark wall time {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
