#!/usr/bin/env python
"""Throughput of the MPI MCA step (DistributedMCA through the engine): automaton-steps/s per core, 1 and 2 ranks.

    python tools/bench_mca_mpi.py               # 1e5 and 1e6 automata, 1 and 2 ranks
    python tools/bench_mca_mpi.py --zones 1e5 --packing hex_x

(``--zones`` counts automata here.) Each case runs under ``mpiexec -n P`` a periodic-x MCA
block (contacts on) with random velocities through the engine's full step: ghost exchange,
the seven stages with the per-stage exchanges, the reduction; after a warm-up step. The
serial kernel rates and the LAMMPS / ESyS-Particle comparison are in tools/bench_mca.py. Reported: median over the repeats
and the spread (min-max), per core, and the parallel efficiency relative to 1 rank
measured in the same invocation. Timings on a shared 2-core machine are noisy: compare
ratios from one run, not absolute numbers across runs.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

JOB = """
[time]
steps = 1000000
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "mca"
packing = "{packing}"
material = "steel"
x = [0.0, {lx}]
y = [0.0, {ly}]
cell = 0.001
"""


def worker(zones, steps, repeat, packing="square"):
    import numpy as np

    sys.path.insert(0, ROOT)
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.parallel.comm import init

    world = init()
    n = int(round(math.sqrt(zones)))
    job = parse_job(JOB.format(lx=n * 1e-3, ly=n * 1e-3, packing=packing), source="bench")
    sim = Simulation(job, world)
    a = sim.mca.sys.a
    k = sim.mca.n_owned
    rng = np.random.default_rng(world.rank)
    a["vx"][:k] = 1e-3 * rng.standard_normal(k)
    a["vy"][:k] = 1e-3 * rng.standard_normal(k)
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
    if world.rank == 0:
        print(json.dumps({"zones": sim.automaton_count(), "steps": steps,
                          "ranks": world.size, "times": times}))


def run_case(zones, ranks, repeat, packing):
    steps = max(5, int(1e7 / zones))
    mpiexec = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    cmd = [mpiexec if os.path.exists(mpiexec) else "mpiexec", "-n", str(ranks),
           sys.executable, os.path.abspath(__file__), "--worker", "--zones", str(zones),
           "--steps", str(steps), "--repeat", str(repeat), "--packing", packing]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=1800)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=20, help=argparse.SUPPRESS)
    ap.add_argument("--packing", default="square", choices=("square", "hex_x", "hex_y"))
    args = ap.parse_args()
    if args.worker:
        worker(int(args.zones[0]), args.steps, args.repeat, args.packing)
        return
    import numpy as np

    print(f"{'automata':>9} {'ranks':>5} {'autom.-steps/s/core (median)':>27} {'spread':>21} "
          f"{'efficiency':>10}")
    for zones in args.zones:
        base = None
        for ranks in args.ranks:
            r = run_case(int(zones), ranks, args.repeat, args.packing)
            rates = np.array([r["zones"] * r["steps"] / t / ranks for t in r["times"]])
            med = float(np.median(rates))
            base = med if base is None else base
            print(f"{r['zones']:>9d} {ranks:>5d} {med:>27.3e} "
                  f"{rates.min():>10.3e}-{rates.max():.3e} {med / base:>10.0%}", flush=True)


if __name__ == "__main__":
    main()
