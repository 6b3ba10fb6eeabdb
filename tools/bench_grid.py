#!/usr/bin/env python
"""Throughput of the Wilkins grid step: zone-steps per second per core, 1 and 2 ranks.

    python tools/bench_grid.py                  # 1e5 and 1e6 zones, 1 and 2 ranks, 3 repeats
    python tools/bench_grid.py --zones 1e5 --ranks 1 2 4
    python tools/bench_grid.py --baseline /path/to/other/tree --repeat 5

Each case runs under ``mpiexec -n P`` a periodic-x elastic block with an initial velocity
field (all zones active; the full step: node update, halo exchange, zone update, the
reduction, the column hand-over check every 20 steps), after a warm-up step that loads the
compiled kernels. Every repeat is its own ``mpiexec`` run, timing ``--steps`` steps.

With ``--baseline TREE`` the same cases run with the ``hpc_mca`` package of another source
tree (e.g. a ``git worktree`` of the base commit), interleaved repeat by repeat with this
tree (this, baseline, this, baseline, ...) so that a change of the machine's load hits
both alike; the ratio this/baseline is the median of the per-repeat ratios.

Reported per case: median rate per core over the repeats and the spread (min-max), the
parallel efficiency (median rate per core relative to 1 rank of the same tree, measured in
the same invocation), the median rate per CPU-second of the busiest rank (CPU time instead
of wall time: less sensitive to other jobs taking the cores, not to their sharing of the
caches), the columns handed over and the time spent in hand-overs, and the load average
(1 min) before and after the case. On a shared 2-core machine the timings are
noisy, and 2 ranks on 2 cores compete with whatever else runs: compare ratios from one run,
and read them with the load average.
"""
import argparse
import json
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import run_case  # noqa: E402  (runs a case under mpiexec)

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


def worker(zones, steps, repeat, tree):
    """One case on this rank: time ``repeat`` batches of ``steps`` steps (JSON on rank 0)."""
    sys.path.insert(0, tree)
    import time

    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.grid import layout as L
    from hpc_mca.parallel.comm import init

    world = init()
    n = int(round(math.sqrt(zones)))
    job = parse_job(JOB.format(lx=n * 1e-3, ly=n * 1e-3), source="bench")
    sim = Simulation(job, world, log=lambda *a: None)
    for part in sim.grid.parts:         # a smooth velocity field so every zone works
        own = part.owned_node_slice()
        cols = part.start + np.arange(part.n_owned)
        part.nodes[L.N_VX, own, :] = 1e-2 * np.sin(2 * np.pi * cols / n)[:, None]
    sim.grid.exchange_halos()
    sim.energy_interval = 10 ** 9       # diagnostics off: time the step itself
    sim.advance()                       # warm-up: compile / load the numba cache
    times, cpu = [], []
    for _ in range(repeat):
        world.barrier()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            sim.advance()
        c1 = time.process_time()
        world.barrier()
        times.append(time.perf_counter() - t0)
        cpu.append(float(world.min_array([-(c1 - c0)])[0]) * -1.0)   # the busiest rank
    grid = sim.grid
    moved = int(world.sum_array([grid.columns_moved])[0])
    hand_s = float(world.sum_array([grid.handover_seconds])[0])
    import hpc_mca
    if world.rank == 0:
        print(json.dumps({"zones": n * n, "steps": steps, "ranks": world.size,
                          "times": times, "cpu_times": cpu, "columns_moved": moved,
                          "handover_s": hand_s,
                          "package": os.path.dirname(hpc_mca.__file__)}))


def run_repeats(zones, ranks, repeat, steps, trees):
    """Per tree: the rates per core of ``repeat`` one-batch runs, interleaved over trees."""
    out = {t: {"rates": [], "cpu_rates": [], "moved": 0, "handover_s": 0.0} for t in trees}
    for _ in range(repeat):
        for tree in trees:
            r = run_case(__file__, zones, ranks, 1, steps, ("--tree", tree))
            if os.path.realpath(r["package"]) != os.path.realpath(os.path.join(tree, "hpc_mca")):
                raise SystemExit(f"bench_grid: the worker imported {r['package']}, "
                                 f"not the package of {tree}")
            out[tree]["zones"] = r["zones"]
            out[tree]["rates"] += [r["zones"] * r["steps"] / t / ranks for t in r["times"]]
            out[tree]["cpu_rates"] += [r["zones"] * r["steps"] / t / ranks
                                       for t in r["cpu_times"]]
            out[tree]["moved"] += r["columns_moved"]
            out[tree]["handover_s"] += r["handover_s"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", metavar="TREE",
                    help="source tree of a baseline hpc_mca (e.g. a worktree of the base "
                         "commit), run interleaved with this one")
    ap.add_argument("--json", metavar="FILE", help="write every measured rate to FILE")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", default=ROOT, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=0,
                    help="steps per repeat (default: about 2e7 zone-steps, at least 5)")
    args = ap.parse_args()
    if args.worker:
        worker(int(args.zones[0]), args.steps, args.repeat, args.tree)
        return 0
    if args.repeat < 1 or any(z < 1 for z in args.zones) or any(r < 1 for r in args.ranks):
        print("bench_grid: --repeat, --zones and --ranks must be >= 1", file=sys.stderr)
        return 2
    trees = [ROOT]
    if args.baseline:
        base = os.path.abspath(args.baseline)
        if not os.path.isfile(os.path.join(base, "hpc_mca", "__init__.py")):
            print(f"bench_grid: --baseline {args.baseline}: no hpc_mca package there",
                  file=sys.stderr)
            return 2
        trees.append(base)
    label = {ROOT: "this", trees[-1]: "baseline"} if len(trees) > 1 else {ROOT: "this"}
    print(f"{'zones':>9} {'ranks':>5} {'tree':>8} {'zone-steps/s/core':>17} "
          f"{'spread':>21} {'eff.':>5} {'per CPU-s':>9} {'moved':>5} {'handover_s':>10} "
          f"{'load':>11}")
    record = []
    for zones in args.zones:
        steps = args.steps or max(5, int(2e7 / zones))
        first = {}
        for ranks in args.ranks:
            load0 = os.getloadavg()[0]
            res = run_repeats(int(zones), ranks, args.repeat, steps, trees)
            load1 = os.getloadavg()[0]
            for tree in trees:
                r = res[tree]
                rates = np.array(r["rates"])
                med = float(np.median(rates))
                first.setdefault(tree, med)
                cpu = float(np.median(r["cpu_rates"]))
                print(f"{r['zones']:>9d} {ranks:>5d} {label[tree]:>8} {med:>17.3e} "
                      f"{rates.min():>10.3e}-{rates.max():.3e} {med / first[tree]:>5.0%} "
                      f"{cpu:>9.3e} {r['moved']:>5d} {r['handover_s']:>10.3f} "
                      f"{load0:>5.2f}-{load1:.2f}", flush=True)
                record.append({"zones": r["zones"], "ranks": ranks, "tree": tree,
                               "steps": steps, "rates": r["rates"], "median": med,
                               "cpu_rates": r["cpu_rates"], "cpu_median": cpu,
                               "efficiency": med / first[tree], "columns_moved": r["moved"],
                               "handover_s": r["handover_s"], "load": [load0, load1]})
            if len(trees) > 1:
                ratio = np.array(res[ROOT]["rates"]) / np.array(res[trees[1]]["rates"])
                print(f"{'':>9} {'':>5} {'ratio':>8} {np.median(ratio):>17.2f} "
                      f"{ratio.min():>10.2f}-{ratio.max():.2f}  (this / baseline, "
                      f"per interleaved repeat)", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(record, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
