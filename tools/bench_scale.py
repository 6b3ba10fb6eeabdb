#!/usr/bin/env python
"""Memory and set-up time per rank against the rank count: does each rank hold only its strip?

    python tools/bench_scale.py                        # P = 1 2 4 8, ~4e6 items, grid + automata
    python tools/bench_scale.py --zones 4e6 --automata 0 --ranks 1 2 4 8 --out docs/scale
    python tools/bench_scale.py --zones 1e6 --automata 1e6 --reestimate docs/memory_scale_hybrid.csv
                                                       # new check estimate, same measurements
    python tools/bench_scale.py --worker JOB.toml OUT  # (internal) one measurement, under mpiexec

For each P the job runs on P ranks launched with the venv's ``mpiexec``, and every rank reports

* the peak resident memory of the process (``ru_maxrss``) before the job is read — the fixed
  cost of one process (Python, numpy, numba, mpi4py) — and after ``hpc-mca run JOB --steps
  10`` in the same process (set-up, kernel loading and ten steps: every page of the state
  touched; the job has 10 steps, so the run ends without a checkpoint);
* the time of that run outside its time loop (set-up, kernel loading, outputs).

Oversubscribing the cores is fine: memory does not depend on timing (set-up times are then
only indicative). Printed next to each P: the largest rank's peak, the bar
1.2 x (peak at P = 1 - fixed(1)) / P + fixed(P) (fixed(P): the peak of a P-rank run of a
~100-item job of the same kinds: interpreter, libraries, MPI and its shared-memory segments
for P ranks, the loaded kernels), and what ``hpc-mca check --ranks P`` predicts
(``hpc_mca.config.sizes.estimate_memory`` for a run without a checkpoint; ``check`` itself
also counts one). ``--out PREFIX`` writes PREFIX.csv and PREFIX.png.

The job: a grid block with an automata layer on top (square packing, d = h, coupled), the
automata fraction set by ``--automata``; periodic along x, elastic steel, so the strips are
cut along x like a wide contact spot's.
"""
import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MiB = 1024.0 ** 2


def job_text(zones, automata, h=1e-3):
    """A periodic grid block of ~``zones`` zones under an automata layer of ~``automata``."""
    total_rows_ratio = 8                       # width : height of the whole stack
    items = zones + automata
    nx = max(int(round((items * total_rows_ratio) ** 0.5)), 8)
    ny_grid = max(int(round(zones / nx)), 2) if zones else 0
    ny_mca = max(int(round(automata / nx)), 2) if automata else 0
    text = ("[job]\nname = \"bench_scale\"\n[time]\nsteps = 10\ncourant = 0.5\n"
            "[domain]\nperiodic_x = true\n"
            '[[materials]]\nname = "steel"\ndensity = 7800.0\nyoung = 210e9\npoisson = 0.3\n')
    y = 0.0
    if ny_grid:
        text += (f'[[blocks]]\nkind = "grid"\nmaterial = "steel"\nx = [0.0, {nx * h!r}]\n'
                 f"y = [0.0, {ny_grid * h!r}]\ncell = {h!r}\n")
        y = ny_grid * h
    if ny_mca:
        text += (f'[[blocks]]\nkind = "mca"\nmaterial = "steel"\nx = [0.0, {nx * h!r}]\n'
                 f"y = [{y!r}, {y + ny_mca * h!r}]\ncell = {h!r}\n")
    text += "[output]\nsensor_interval = 10\n"
    return text


def peak_rss():
    """Peak resident set size of this process so far, bytes (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def worker(path, out):
    """One measurement on the ranks of this MPI world; rank 0 prints a JSON line.

    The job runs as ``hpc-mca run JOB --steps 10`` in this process, so the peak includes the
    set-up (assembly), the first steps (every page of the state touched) and the final
    checkpoint-free exit; the set-up time is the assembly, timed on its own first."""
    fixed = peak_rss()
    from hpc_mca.cli.main import main as cli_main
    from hpc_mca.parallel.comm import init
    import hpc_mca.engine.stages                               # noqa: F401
    world = init()
    fixed = max(fixed, peak_rss())
    world.barrier()
    t0 = time.perf_counter()
    rc = cli_main(["run", path, "--out", out, "--steps", "10", "--overwrite"])
    elapsed = time.perf_counter() - t0
    summary = {}
    if world.rank == 0 and rc == 0:
        with open(os.path.join(out, "summary.json")) as f:
            summary = json.load(f)
    wall = world.bcast(summary.get("wall_s", float("nan")))
    mine = {"rank": world.rank, "fixed_B": fixed, "peak_B": peak_rss(),
            # the run's time outside its time loop: assembly, kernel loading, outputs
            "setup_s": elapsed - wall, "rc": rc}
    rows = world.allgather(mine)
    if world.rank == 0:
        print("RESULT " + json.dumps(rows), flush=True)


def measure(job_path, ranks):
    """Per-rank rows of one P (runs the worker under the venv's mpiexec)."""
    mpiexec = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    out = os.path.join(os.path.dirname(job_path), f"out{ranks}")
    cmd = ([mpiexec, "-n", str(ranks)] if ranks > 1 else []) + \
        [sys.executable, os.path.abspath(__file__), "--worker", job_path, out]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    line = next(l for l in out.splitlines() if l.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--zones", type=float, default=2e6)
    ap.add_argument("--automata", type=float, default=2e6)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--out", help="PREFIX of PREFIX.csv and PREFIX.png")
    ap.add_argument("--reestimate", metavar="CSV",
                    help="no runs: rewrite --out from the measured CSV with the present "
                         "estimate of hpc-mca check (same --zones / --automata)")
    args = ap.parse_args()
    if args.worker:
        return worker(*args.worker)
    if args.reestimate:
        return reestimate(args.reestimate, args.zones, args.automata, args.out or
                          os.path.splitext(args.reestimate)[0])
    from hpc_mca.config import load_job
    from hpc_mca.config.sizes import estimate_memory
    rows = []
    with tempfile.TemporaryDirectory() as work:
        path = os.path.join(work, "job.toml")
        with open(path, "w") as f:
            f.write(job_text(int(args.zones), int(args.automata)))
        job = load_job(path)
        # the fixed cost of one process: the peak of the same run on a job of ~100 items of
        # the same kinds (interpreter, libraries, MPI, the loaded kernels)
        tiny = os.path.join(work, "tiny.toml")
        with open(tiny, "w") as f:
            f.write(job_text(100 if args.zones else 0, 100 if args.automata else 0))
        # measured on P ranks for each P: a process of a P-rank run holds more than one of
        # a 1-rank run (MPI's shared-memory segments, the several-rank block)
        fixed_of = {}
        base = None
        for P in args.ranks:
            fixed_of[P] = fixed = max(r["peak_B"] for r in measure(tiny, P))
            print(f"fixed cost of one process of a {P}-rank run (a ~100-item job of the "
                  f"same kinds): {fixed / MiB:.1f} MiB", flush=True)
            per = measure(path, P)
            peak = max(r["peak_B"] for r in per)
            setup = max(r["setup_s"] for r in per)
            if base is None:
                base = (peak - fixed, P)        # the strip share of the first P, fixed less
            bar = 1.2 * base[0] * base[1] / P + fixed
            est = estimate_memory(job, P, checkpoint=False).per_rank
            row = {"ranks": P, "peak_MiB": peak / MiB, "fixed_MiB": fixed / MiB,
                   "bar_MiB": bar / MiB, "estimate_MiB": est / MiB, "setup_s": setup,
                   "load": os.getloadavg()[0]}
            rows.append(row)
            print(f"P = {P:3d}: peak {peak / MiB:8.1f} MiB per rank (fixed {fixed / MiB:6.1f}), "
                  f"bar {bar / MiB:8.1f}, check's estimate {est / MiB:8.1f} "
                  f"({(est - peak) / peak:+.0%}), set-up {setup:6.2f} s, load {row['load']:.1f}", flush=True)
    if args.out:
        write_outputs(rows, args.out, f"{args.zones:.0e} zones + {args.automata:.0e} automata")


def write_outputs(rows, prefix, title):
    """PREFIX.csv (one row per P) and PREFIX.png (peak, bar, estimate, fixed; set-up)."""
    with open(prefix + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    P = [r["ranks"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(P, [r["peak_MiB"] for r in rows], "o-", label="measured peak, largest rank")
    a.plot(P, [r["bar_MiB"] for r in rows], "k--", label="1.2 x strip share + fixed")
    a.plot(P, [r["estimate_MiB"] for r in rows], "s:", label="hpc-mca check estimate")
    a.plot(P, [r["fixed_MiB"] for r in rows], "g-", lw=0.8, label="fixed cost of a process")
    a.set_xscale("log", base=2)
    a.set_yscale("log")
    a.set_xlabel("ranks P")
    a.set_ylabel("peak resident memory per rank (MiB)")
    a.legend(fontsize=8)
    b.plot(P, [r["setup_s"] for r in rows], "o-")
    b.set_xscale("log", base=2)
    b.set_xlabel("ranks P")
    b.set_ylabel("set-up time, largest rank (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(prefix + ".png", dpi=110)
    print("wrote", prefix + ".csv", prefix + ".png")


def reestimate(csv_path, zones, automata, prefix):
    """Rewrite a measured PREFIX.csv / .png with the present ``hpc-mca check`` estimate (the
    measurements unchanged): for a change of the estimate alone, without rerunning."""
    from hpc_mca.config import parse_job
    from hpc_mca.config.sizes import estimate_memory
    job = parse_job(job_text(int(zones), int(automata)))
    with open(csv_path) as f:
        rows = [{k: (int(v) if k == "ranks" else float(v)) for k, v in r.items()}
                for r in csv.DictReader(f)]
    for r in rows:
        r["estimate_MiB"] = estimate_memory(job, r["ranks"], checkpoint=False).per_rank / MiB
        print(f"P = {r['ranks']:3d}: peak {r['peak_MiB']:8.1f} MiB, check's estimate "
              f"{r['estimate_MiB']:8.1f} ({(r['estimate_MiB'] - r['peak_MiB']) / r['peak_MiB']:+.0%})")
    write_outputs(rows, prefix, f"{zones:.0e} zones + {automata:.0e} automata")

if __name__ == "__main__":
    sys.exit(main())
