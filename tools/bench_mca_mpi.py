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
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import print_table, run_case, time_steps  # noqa: E402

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
    times = time_steps(sim, world, steps, repeat)
    count = sim.automaton_count()       # collective: every rank
    if world.rank == 0:
        print(json.dumps({"zones": count, "steps": steps,
                          "ranks": world.size, "times": times}))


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
    print_table("automata", args.zones, args.ranks, args.repeat,
                lambda n: max(5, int(1e7 / n)),
                lambda n, r, rep, st: run_case(__file__, n, r, rep, st, ("--packing", args.packing)))

if __name__ == "__main__":
    main()
