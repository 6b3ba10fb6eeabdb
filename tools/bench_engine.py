#!/usr/bin/env python
"""Time per step of whole jobs through the engine, against another version of the code.

    python tools/bench_engine.py --base /path/to/old/checkout         # the issue's ratios
    python tools/bench_engine.py --curve --out docs/overhead.csv       # time per step vs items
    python tools/bench_engine.py --base . --base-env HPC_MCA_STAGED=1 --ranks 2
                                        # several ranks: compiled block vs step-by-step

Each case runs ``hpc-mca run JOB --steps N`` (and 3N) as a user would, on 1 or 2 ranks, and
takes the time per step from the difference of the two runs' ``wall_s`` in ``summary.json``
(so set-up, compilation and the first sensor flush cancel). With ``--base`` every case is
run with the base checkout's venv too, interleaved (base, new, base, new, ...), and the
ratio base/new of the medians is printed with the spread and the load average: absolute
timings on a shared machine are noisy, ratios from one invocation much less.

Cases (``--cases``): ``default`` (the embedded default job, 1200 zones + 280 automata),
``friction`` (jobs/friction.toml, 6000 zones + 900 automata), ``hybrid_N3`` and ``mca_core``
(tools/friction_compare.py's coarse hybrid and automata-bodies variants: their cost per
step). ``--curve`` times generated jobs of 1e2 to 1e6 items (grid, automata, hybrid) on
1 and 2 ranks: the per-step overhead of the engine where the kernels are negligible.
"""
import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def job_text(case):
    """Job file text of a named case (steps set by the caller)."""
    if case == "default":
        return open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")).read()
    if case == "friction":
        return open(os.path.join(ROOT, "jobs", "friction.toml")).read()
    if case in ("hybrid_N3", "mca_core"):
        sys.path.insert(0, os.path.join(ROOT, "tools"))
        import friction_compare as fc
        return fc.variant(case, 4e-8, "full", 1.5, (0.45, 4e10), 2e11, rules="brittle")
    m = re.fullmatch(r"(grid|mca|hybrid)_(\d+)", case)
    if m:
        return curve_job(m.group(1), int(m.group(2)))
    raise ValueError(f"unknown case {case!r}")


def curve_job(kind, items):
    """A periodic elastic block of about ``items`` zones / automata (hybrid: half each)."""
    h = 1e-3
    ny = max(int(round((items / 4) ** 0.5)), 2)
    nx = max(items // ny, 4)
    text = ("[time]\nsteps = 1000000\ncourant = 0.5\n[domain]\nperiodic_x = true\n"
            '[[materials]]\nname = "steel"\ndensity = 7800.0\nyoung = 210e9\npoisson = 0.3\n'
            "[grid]\nviscosity_linear = 0.1\nhourglass = 0.05\n")
    if kind == "hybrid":
        ny2 = max(ny // 2, 2)
        blocks = [("grid", 0.0, ny2 * h), ("mca", ny2 * h, 2 * ny2 * h)]
    else:
        blocks = [(kind, 0.0, ny * h)]
    for k, y0, y1 in blocks:
        text += (f'[[blocks]]\nkind = "{k}"\nmaterial = "steel"\nx = [0.0, {nx * h!r}]\n'
                 f"y = [{y0!r}, {y1!r}]\ncell = {h!r}\n")
    text += ('[[boundaries]]\nside = "top"\ntype = "velocity"\n'
             'vx = { type = "ramp", value = 0.1, rise = 1e-6 }\n[mca]\ncontacts = true\n'
             "[output]\nsensor_interval = 10\n")
    return text


def set_steps(text, steps):
    text = re.sub(r"^end = .*$", f"steps = {steps}", text, count=1, flags=re.M)
    return re.sub(r"^steps = .*$", f"steps = {steps}", text, count=1, flags=re.M)


def run_once(tree, text, steps, ranks, work, extra_env=None):
    """(wall_s of the run, CPU seconds of the whole process tree) of one run of ``text`` to
    ``steps`` steps with the code of ``tree`` (and ``extra_env`` in its environment)."""
    job = os.path.join(work, "job.toml")
    with open(job, "w") as f:
        f.write(set_steps(text, steps))
    out = os.path.join(work, "out")
    py = os.path.join(tree, ".venv", "bin", "python")
    cmd = [py, "-m", "hpc_mca", "run", job, "--out", out, "--overwrite"]
    if ranks > 1:
        cmd = [os.path.join(tree, ".venv", "bin", "mpiexec"), "-n", str(ranks)] + cmd
    env = dict(os.environ, PYTHONPATH=tree, **(extra_env or {}))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=work, env=env,
                   timeout=3600)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f)["wall_s"], cpu


def per_step(tree, text, steps, ranks, work, clock="wall", extra_env=None):
    """Seconds per step from runs of N and 3N steps: wall time of the run, or (``clock =
    "cpu"``) CPU time of all ranks / ranks (less sensitive to other load on the machine, but
    on several ranks it counts the busy-polling of MPI while a rank waits)."""
    w1, c1 = run_once(tree, text, steps, ranks, work, extra_env)
    w3, c3 = run_once(tree, text, 3 * steps, ranks, work, extra_env)
    if clock == "cpu":
        return (c3 - c1) / (2 * steps) / ranks
    return (w3 - w1) / (2 * steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="checkout of the code to compare with (its own .venv)")
    ap.add_argument("--base-env", action="append", default=[], metavar="NAME=VALUE",
                    help="environment of the base runs only, e.g. HPC_MCA_STAGED=1 with "
                         "--base . to time the step-by-step path of this tree (repeatable)")
    ap.add_argument("--cases", nargs="+", default=["default", "friction", "hybrid_N3",
                                                     "mca_core"])
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per case")
    ap.add_argument("--steps", type=int, default=3000, help="N of the N / 3N runs")
    ap.add_argument("--curve", action="store_true", help="time per step against items")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="time per step from wall time (default) or CPU time")
    ap.add_argument("--out", help="CSV of the results")
    ap.add_argument("--plot", help="with --curve: chart of time per step against items (PNG)")
    args = ap.parse_args()
    base_env = {}
    for item in args.base_env:
        name, eq, value = item.partition("=")
        if not eq or not name:
            ap.error(f"--base-env: expected NAME=VALUE, got {item!r}")
        base_env[name] = value
    trees = [("new", ROOT)] + ([("base", os.path.abspath(args.base))] if args.base else [])
    cases = args.cases
    if args.curve:
        cases = [f"{k}_{n}" for k in ("grid", "mca", "hybrid")
                 for n in (100, 1000, 10000, 100000, 1000000)]
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for case in cases:
            text = job_text(case)
            items = int(re.search(r"_(\d+)$", case).group(1)) if args.curve else None
            steps = args.steps if not items else max(20, min(args.steps, 2_000_000 // items))
            for ranks in args.ranks:
                times = {name: [] for name, _ in trees}
                for _ in range(args.rounds):
                    for name, tree in reversed(trees):          # base first, then new
                        times[name].append(per_step(
                            tree, text, steps, ranks, work, args.clock,
                            base_env if name == "base" else None))
                load = os.getloadavg()[0]
                new = statistics.median(times["new"])
                line = (f"{case:>14} {ranks} rank(s): new {new * 1e6:9.1f} us/step "
                        f"({min(times['new']) * 1e6:.1f}-{max(times['new']) * 1e6:.1f})")
                row = {"case": case, "ranks": ranks, "new_us": new * 1e6,
                       "new_min_us": min(times["new"]) * 1e6,
                       "new_max_us": max(times["new"]) * 1e6, "load": load}
                if "base" in times:
                    base = statistics.median(times["base"])
                    ratios = [b / n for b, n in zip(times["base"], times["new"])]
                    line += (f"  base {base * 1e6:9.1f} us/step  ratio {base / new:5.2f} "
                             f"({min(ratios):.2f}-{max(ratios):.2f})")
                    row.update(base_us=base * 1e6, ratio=base / new, ratio_min=min(ratios),
                               ratio_max=max(ratios))
                print(line + f"  load {load:.1f}", flush=True)
                rows.append(row)
    if args.out:
        import csv
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
            w.writeheader()
            w.writerows(rows)
    if args.plot and args.curve:
        plot_curve(rows, args.plot)


def plot_curve(rows, path):
    """Time per step against items, one line per kind and rank count (log-log)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    styles = {"grid": "C0", "mca": "C1", "hybrid": "C2"}
    for kind, colour in styles.items():
        for ranks, ls in ((1, "-"), (2, "--")):
            pts = sorted((int(r["case"].split("_")[1]), r["new_us"]) for r in rows
                         if r["case"].startswith(kind + "_") and r["ranks"] == ranks)
            if pts:
                ax.plot(*zip(*pts), ls, color=colour, marker="o",
                        label=f"{kind}, {ranks} rank{'s' if ranks > 1 else ''}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("items (zones + automata) of the job")
    ax.set_ylabel("wall time per step (µs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("per-step cost: overhead at small sizes, kernels at large", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
