"""Shared driver of the MPI throughput benchmarks (tools/bench_grid.py, bench_mca_mpi.py).

A benchmark script runs itself under ``mpiexec -n P`` with ``--worker``; the worker times
``repeat`` batches of engine steps after a warm-up step and prints one JSON line on rank 0.
"""
import json
import os
import subprocess
import sys
import time


def time_steps(sim, world, steps, repeat):
    """Wall time of ``repeat`` batches of ``steps`` engine steps (after one warm-up step)."""
    sim.energy_interval = 10 ** 9       # diagnostics off: time the step itself
    sim.advance()                       # warm-up: compile / load the numba cache
    times = []
    for _ in range(repeat):
        world.barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.advance()
        world.barrier()
        times.append(time.perf_counter() - t0)
    return times


def run_case(script, items, ranks, repeat, steps, extra=()):
    """Run ``script --worker`` under mpiexec and return its JSON record."""
    mpiexec = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    cmd = [mpiexec if os.path.exists(mpiexec) else "mpiexec", "-n", str(ranks),
           sys.executable, os.path.abspath(script), "--worker", "--zones", str(items),
           "--steps", str(steps), "--repeat", str(repeat), *extra]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=1800)
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_table(label, cases, ranks_list, repeat, steps_for, run):
    """Median rate per core, spread and efficiency vs the first rank count, per size."""
    import numpy as np

    print(f"{label:>9} {'ranks':>5} {'steps/s/core x items (median)':>30} {'spread':>21} "
          f"{'efficiency':>10}")
    for items in cases:
        base = None
        for ranks in ranks_list:
            r = run(int(items), ranks, repeat, steps_for(items))
            rates = np.array([r["zones"] * r["steps"] / t / ranks for t in r["times"]])
            med = float(np.median(rates))
            base = med if base is None else base
            print(f"{r['zones']:>9d} {ranks:>5d} {med:>30.3e} "
                  f"{rates.min():>10.3e}-{rates.max():.3e} {med / base:>10.0%}", flush=True)
