#!/usr/bin/env python
"""Where the memory of a run's set-up goes: tracemalloc per phase of ``assemble`` on 1 rank.

    python tools/profile_setup.py --zones 2e5 --automata 2e5      # the bench_scale job
    python tools/profile_setup.py --zones 1e6 --automata 1e6
    python tools/profile_setup.py --job JOB.toml

Wraps the set-up's main builders (strip selection, pair search, local systems, adjacency,
the DistributedMCA, the grid, the coupling) and prints for each call, in call order and
indented by nesting, the traced memory (MiB) held at entry and exit and the peak inside
it, with the process's resident memory (psutil) at exit. A tiny job is assembled first so
the kernels' loading is not counted. tracemalloc sees numpy arrays and Python
objects, not numba's allocations inside kernels (the builders make none of job size).
"""
import argparse
import functools
import os
import sys
import tempfile
import tracemalloc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
MiB = 2.0 ** 20

# (module, attribute path) of the wrapped phases
PHASES = [
    ("hpc_mca.scenes.assemble", "_assemble"),
    ("hpc_mca.scenes.assemble", "_attach_automata"),
    ("hpc_mca.scenes.assemble", "_nearest_automata"),
    ("hpc_mca.scenes.strip_automata", "coupled_selection"),
    ("hpc_mca.scenes.strip_automata", "build_strip"),
    ("hpc_mca.scenes.strip_automata", "Selection.__init__"),
    ("hpc_mca.scenes.strip_automata", "near_lines"),
    ("hpc_mca.mca.packing", "lattice_pairs"),
    ("hpc_mca.mca.system", "MCASystem.__init__"),
    ("hpc_mca.mca.system", "MCASystem.from_state"),
    ("hpc_mca.mca.system", "MCASystem.build_adjacency"),
    ("hpc_mca.mca.system", "MCASystem.rebuild_neighbours"),
    ("hpc_mca.mca.distributed", "DistributedMCA.__init__"),
    ("hpc_mca.mca.distributed", "DistributedMCA._rebuild_local"),
    ("hpc_mca.coupling.lattice", "scale_half_automata"),
    ("hpc_mca.coupling.lattice", "coupling_table"),
    ("hpc_mca.coupling.interface", "Coupling.__init__"),
    ("hpc_mca.grid.solver", "GridSolver.__init__"),
    ("hpc_mca.grid.solver", "GridSolver.finish_setup"),
    ("hpc_mca.engine.sensors", "Sensors.__init__"),
]

_rows = []
_stack = []


def _rss():
    """Resident memory of this process now, bytes (Linux: /proc/self/status)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise OSError("no VmRSS in /proc/self/status")


def _wrap(name, fn):
    @functools.wraps(fn)
    def inner(*args, **kwargs):
        cur0, peak0 = tracemalloc.get_traced_memory()
        if _stack:                      # the enclosing call's peak so far
            _stack[-1] = max(_stack[-1], peak0)
        _stack.append(cur0)
        tracemalloc.reset_peak()
        row = [len(_stack) - 1, name, cur0, 0, 0, 0]
        _rows.append(row)
        try:
            return fn(*args, **kwargs)
        finally:
            cur1, peak1 = tracemalloc.get_traced_memory()
            peak = max(_stack.pop(), peak1)
            row[3:] = [cur1, peak, _rss()]
            if _stack:
                _stack[-1] = max(_stack[-1], peak)
            tracemalloc.reset_peak()
    return inner


def install():
    import importlib
    for mod, path in PHASES:
        m = importlib.import_module(mod)
        owner, attr = m, path
        if "." in path:
            cls, attr = path.split(".")
            owner = getattr(m, cls)
        fn = owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr)
        if isinstance(fn, classmethod):
            setattr(owner, attr, classmethod(_wrap(path, fn.__func__)))
        elif isinstance(fn, staticmethod):
            setattr(owner, attr, staticmethod(_wrap(path, fn.__func__)))
        else:
            setattr(owner, attr, _wrap(path, fn))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones", type=float, default=2e5)
    ap.add_argument("--automata", type=float, default=2e5)
    ap.add_argument("--job", help="a job file instead of the bench_scale job")
    ap.add_argument("--steps", type=int, default=0,
                    help="then run N steps (engine.runner.Runner, no output) and print "
                         "their traced peak and the resident memory")
    args = ap.parse_args()
    from bench_scale import job_text
    from hpc_mca.config import load_job
    from hpc_mca.parallel.comm import init
    from hpc_mca.scenes.assemble import assemble
    world = init()
    install()
    with tempfile.TemporaryDirectory() as work:
        tiny = os.path.join(work, "tiny.toml")
        path = os.path.join(work, "job.toml")
        with open(tiny, "w") as f:
            f.write(job_text(100, 100))
        if args.job:
            path = args.job
        else:
            with open(path, "w") as f:
                f.write(job_text(int(args.zones), int(args.automata)))
        assemble(load_job(tiny), world).release()
        _rows.clear()
        job = load_job(path)
        rss0 = _rss()
        tracemalloc.start()
        model = assemble(job, world)
        cur, peak = tracemalloc.get_traced_memory()
        rss1 = _rss()
        print(f"{'phase':48s} {'entry':>8s} {'exit':>8s} {'peak':>8s} {'rss':>8s}  (MiB)")
        for depth, name, c0, c1, pk, rss in _rows:
            print(f"{'  ' * depth + name:48s} {c0 / MiB:8.1f} {c1 / MiB:8.1f} "
                  f"{pk / MiB:8.1f} {rss / MiB:8.1f}")
        print(f"assemble: held {cur / MiB:.1f} MiB after (peak: the _assemble row); "
              f"RSS {rss0 / MiB:.1f} -> {rss1 / MiB:.1f} MiB")
        if args.steps:
            from hpc_mca.engine.runner import Runner
            tracemalloc.reset_peak()
            runner = Runner(model, out_dir=None, log=lambda *a, **k: None)
            n = 0
            while n < args.steps and not runner.finished():
                runner.advance()
                n += 1
            cur, peak = tracemalloc.get_traced_memory()
            print(f"{n} steps: held {cur / MiB:.1f} MiB, traced peak {peak / MiB:.1f} MiB; "
                  f"RSS {_rss() / MiB:.1f} MiB")
        tracemalloc.stop()
        model.release()


if __name__ == "__main__":
    sys.exit(main())
