#!/usr/bin/env python
"""Throughput of the Wilkins grid step: zone-steps per second per core, 1 and 2 ranks.

    python tools/bench_grid.py                 # 1e5 and 1e6 zones, 1 and 2 ranks, 3 repeats
    python tools/bench_grid.py --zones 1e5 --ranks 1 2 4

Each case runs under ``mpiexec -n P`` a periodic-x elastic block with an initial velocity
field (all zones active, full step: node update, halo exchange, zone update, reduction),
after a warm-up step that loads the compiled kernels. Reported: median over the repeats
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
kind = "grid"
material = "steel"
x = [0.0, {lx}]
y = [0.0, {ly}]
cell = 0.001
[grid]
viscosity_quadratic = 2.0
viscosity_linear = 0.1
hourglass = 0.05
"""


def worker(zones, steps, repeat):
    import numpy as np

    sys.path.insert(0, ROOT)
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.grid import layout as L
    from hpc_mca.parallel.comm import init

    world = init()
    n = int(round(math.sqrt(zones)))
    job = parse_job(JOB.format(lx=n * 1e-3, ly=n * 1e-3), source="bench")
    sim = Simulation(job, world)
    for part in sim.grid.parts:         # a smooth velocity field so every zone works
        own = part.owned_node_slice()
        cols = part.start + np.arange(part.n_owned)
        part.nodes[own, :, L.N_VX] = 1e-2 * np.sin(2 * np.pi * cols / n)[:, None]
    sim.grid.exchange_halos()
    times = time_steps(sim, world, steps, repeat)
    if world.rank == 0:
        print(json.dumps({"zones": n * n, "steps": steps, "ranks": world.size,
                          "times": times}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=20, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(int(args.zones[0]), args.steps, args.repeat)
        return
    print_table("zones", args.zones, args.ranks, args.repeat,
                lambda n: max(5, int(2e7 / n)),
                lambda n, r, rep, st: run_case(__file__, n, r, rep, st, ()))

if __name__ == "__main__":
    main()
