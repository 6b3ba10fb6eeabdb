#!/usr/bin/env python
"""Roofline data of the grid step: flops and bytes per zone-step, measured rates, ceilings.

    python tools/stream_triad.py --json stream.json          # the machine's ceilings
    python tools/bench_grid.py --zones 1e5 1e6 --ranks 1 --baseline BASE --json bench.json
    python tools/roofline_grid.py --ceilings stream.json --bench bench.json \\
        --png docs/roofline_grid.png --json roofline.json

What it reports, and how each number is obtained:

* **flops per zone-step**, counted from the kernels' source (the Python syntax tree of each
  compute loop): every floating-point add, subtract, multiply, divide and square root in
  the loop body, both sides of a select (the vector loop computes both), index arithmetic
  and integer counters left out. The zone update is counted for an elastic material with
  viscosity and hourglass control on (the benchmark's case; the radial return adds its
  operations for a material that can yield), the node update for a node without prescribed
  velocities, with its four zones (an interior node).
* **bytes per zone-step** between the core and memory when the arrays do not fit in the
  caches (1e6 zones: about 200 MB): every field a kernel reads or writes, 8 bytes each (1 for
  the int8 boundary flags), once per sweep (the neighbouring column that a zone or node
  reads again is still in L1/L2), plus the read-for-ownership of every field that is written
  without being read (write-allocate caches). The field lists are the kernels' own tables.
  The scratch buffer of the zone kernel stays in L1/L2 and is not memory traffic.
* **measured rates** of the two kernels on the benchmark's state (tools/bench_grid.py's
  block, 1e5 and 1e6 zones, one thread, best of ``--repeat`` by thread CPU time), next to
  the scalar kernels they replaced (tests/grid_reference_kernels.py), interleaved; and, with
  ``--bench``, the full step's median rate from a bench_grid.py JSON file: the rate per
  CPU-second of the busiest rank (charted; on a shared machine the wall-clock rate mostly
  measures the other jobs) and the wall-clock rate next to it.
* **ceilings**: the memory bandwidth (the write-allocate triad of tools/stream_triad.py's
  JSON, ``--ceilings``), its clock and float64 peaks without FMA (scalar and AVX2), and the
  divide/square-root unit, measured here: packed ``vdivpd``/``vsqrtpd`` throughput in
  cycles per element (``error_model="numpy"``, so that numba emits no zero test and the loop
  vectorises); the zone kernel's divides and roots then bound it at
  clock / (n_div c_div + n_sqrt c_sqrt) zone-steps/s (one divide/root unit per core, as on
  AMD Zen 3).

Timings on a shared machine are noisy (the load average is printed): best-of-N thread CPU
time is the least disturbed estimate.
"""
import argparse
import ast
import inspect
import json
import os
import sys
import textwrap
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, os.path.join(ROOT, "tools"))

from hpc_mca.grid import kernels as K  # noqa: E402
from hpc_mca.grid import layout as L  # noqa: E402


# ------------------------------------------------------------------------------- flop count
class _FlopCounter(ast.NodeVisitor):
    """Floating-point operations in a loop body (see the module docstring)."""

    def __init__(self, skip_if, int_names):
        self.skip_if = set(skip_if)
        self.int_names = set(int_names)
        self.n = {"add": 0, "mul": 0, "div": 0, "sqrt": 0}

    def visit_Subscript(self, node):          # index arithmetic
        self.visit(node.value)

    def visit_Compare(self, node):            # comparisons are not flops (their operands
        for x in [node.left] + node.comparators:   # may be: count those)
            if not isinstance(x, ast.Compare):
                self.visit(x)

    def visit_If(self, node):
        names = {n.id for n in ast.walk(node.test) if isinstance(n, ast.Name)}
        if names & self.skip_if:
            for x in node.orelse:
                self.visit(x)
            return
        if not (names & {"t", "t1", "j", "i", "k", "dk", "dl", "l"}):
            self.visit(node.test)
        for x in node.body + node.orelse:
            self.visit(x)

    def _op(self, op):
        if isinstance(op, (ast.Add, ast.Sub)):
            self.n["add"] += 1
        elif isinstance(op, ast.Mult):
            self.n["mul"] += 1
        elif isinstance(op, ast.Div):
            self.n["div"] += 1

    def visit_BinOp(self, node):
        self._op(node.op)
        self.generic_visit(node)

    def visit_Assign(self, node):
        if any(isinstance(t, ast.Name) and t.id in self.int_names for t in node.targets):
            return
        self.generic_visit(node)

    def visit_AugAssign(self, node):
        if isinstance(node.target, ast.Name) and node.target.id in self.int_names:
            return
        self._op(node.op)
        self.visit(node.value)

    def visit_Call(self, node):
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr == "sqrt":
            self.n["sqrt"] += 1
        elif isinstance(f, ast.Name) and hasattr(getattr(K, f.id, None), "py_func"):
            # a helper kernel inlined into the loop (e.g. the corner geometry): its flops
            for k, v in body_flops(getattr(K, f.id)).items():
                if k != "total":
                    self.n[k] += v
        for a in node.args:
            self.visit(a)


def _tree(fn):
    return ast.parse(textwrap.dedent(inspect.getsource(getattr(fn, "py_func", fn))))


def body_flops(fn):
    """Flops of a whole (helper) function body."""
    c = _FlopCounter((), ("t1",))
    for stmt in _tree(fn).body[0].body:
        c.visit(stmt)
    out = dict(c.n)
    out["total"] = sum(out.values())
    return out


def loop_flops(fn, loop_var, skip_if=(), int_names=()):
    """Flops of one iteration of the innermost loop over ``loop_var`` in ``fn``'s source."""
    tree = _tree(fn)
    loops = [n for n in ast.walk(tree) if isinstance(n, ast.For)
             and isinstance(n.target, ast.Name) and n.target.id == loop_var]
    body = loops[-1].body
    c = _FlopCounter(skip_if, int_names)
    for stmt in body:
        c.visit(stmt)
    out = dict(c.n)
    out["total"] = sum(out.values())
    return out


def flops_per_zone_step(plastic=False):
    """{kernel: counts} of the zone update (its four compute loops) and the node update."""
    skip = () if plastic else ("plastic",)
    loops = [loop_flops(K._strain_rate_rows, "t", (), ("t1",)),
             loop_flops(K._stress_rows, "t", skip, ("t1",)),
             loop_flops(K._force_rows, "t", (), ("t1", "code")),
             loop_flops(K._step_rows, "t", (), ("nbad", "code"))]
    zone = {k: sum(c[k] for c in loops) for k in loops[0]}
    node = loop_flops(K.node_update_kernel, "j", ("bc_flag",))
    return {"zone_update": zone, "node_update": node}


# ------------------------------------------------------------------------------- byte count
def bytes_per_zone_step(plastic=False):
    """{kernel: bytes} of memory traffic per zone (node) and step, from the kernels' field
    tables (see the module docstring)."""
    zin = [f for f in K.ZONE_IN if plastic or f != L.Z_EPSP] + [L.Z_MAT]
    zout = list(K.ZONE_OUT) + ([L.Z_EPSP] if plastic else [])
    write_only = [f for f in zout if f not in zin]
    zone = 8 * (len(zin) + 4 + len(zout) + len(write_only))   # + dx, dy, vx, vy of a node
    # node update: mass, v, x of the node; the material and the 8 corner forces of the zones
    # (each zone column is read for two node columns, the second time from the cache);
    # external force, prescribed values and their int8 flags; v and x written back
    node = 8 * (5 + 1 + 8 + 2 + 2) + 2 + 8 * 4
    return {"zone_update": zone, "node_update": node,
            "detail": {"zone_read_fields": len(zin) + 4, "zone_written_fields": len(zout),
                       "zone_write_allocate_fields": len(write_only)}}


# ------------------------------------------------------------------------------ measurement
def bench_state(zones):
    """(part, mats, gopt, dt) of tools/bench_grid.py's block, after a few steps."""
    from bench_grid import JOB
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.parallel.comm import SerialWorld

    n = int(round(np.sqrt(zones)))
    sim = Simulation(parse_job(JOB.format(lx=n * 1e-3, ly=n * 1e-3), source="roofline"),
                     SerialWorld(), log=lambda *a: None)
    for part in sim.grid.parts:
        own = part.owned_node_slice()
        cols = part.start + np.arange(part.n_owned)
        part.nodes[L.N_VX, own, :] = 1e-2 * np.sin(2 * np.pi * cols / n)[:, None]
    sim.grid.exchange_halos()
    sim.energy_interval = 10 ** 9
    for _ in range(3):
        sim.advance()
    mats, gopt = sim.grid.numerics()
    return sim.grid.parts[0], mats, gopt, sim.step_size()


def kernel_rates(zones, repeat):
    """Best-of-repeat zone and node kernel rates (per second, thread CPU time), present
    kernels and the reference scalar ones, interleaved."""
    import grid_reference_kernels as REF

    part, mats, gopt, dt = bench_state(zones)
    n_zones = part.n_owned * part.geom.ny
    mods = {"present": K, "reference": REF}
    arrays = {name: (part.nodes.copy(), part.zones.copy()) for name in mods}
    err = np.zeros(5, dtype=np.int64)
    times = {(name, kern): [] for name in mods for kern in ("zone", "node")}
    for r in range(repeat + 1):
        for name, mod in mods.items():
            nodes, zz = arrays[name]
            t0 = time.thread_time()
            mod.node_update_kernel(nodes, zz, part.fext, part.bc_flag, part.bc_val, 1,
                                   1 + part.n_owned, dt, dt)
            t1 = time.thread_time()
            mod.zone_update_kernel(nodes, zz, mats, part.geom.h, dt, gopt[0], gopt[1],
                                   gopt[2], err)
            t2 = time.thread_time()
            if r:                          # the first round compiles / loads the caches
                times[(name, "node")].append(t1 - t0)
                times[(name, "zone")].append(t2 - t1)
    out = {}
    for (name, kern), ts in times.items():
        ts = np.array(ts)
        out[f"{kern}_{name}"] = {"best": n_zones / ts.min(), "median": n_zones / np.median(ts)}
    return n_zones, out


def divider_cycles(clock_hz, repeat):
    """Cycles per element of packed float64 divide and square root (throughput)."""
    from numba import njit

    @njit(error_model="numpy")
    def div(y, a, n):
        for _ in range(n):
            for i in range(y.shape[0]):
                y[i] = a / y[i]

    @njit(error_model="numpy")
    def sqrt(y, z, n):
        for _ in range(n):
            for i in range(y.shape[0]):
                z[i] = np.sqrt(y[i])

    y = np.linspace(1.0, 2.0, 512)
    z = np.empty_like(y)
    n = 20000
    out = {}
    for name, fn in (("div", lambda: div(y, 1.0000001, n)), ("sqrt", lambda: sqrt(y, z, n))):
        fn()
        best = min(_thread_time(fn) for _ in range(repeat))
        out[name] = best * clock_hz / (n * y.size)
    return out


def _thread_time(fn):
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


# ----------------------------------------------------------------------------------- report
def roofline(ceilings, bench, sizes, repeat):
    bw = ceilings["bandwidth"]["triad"]["write_allocate_GBs"] * 1e9
    cp = ceilings["compute"]
    clock = cp["clock_GHz"] * 1e9
    flops = flops_per_zone_step()
    nbytes = bytes_per_zone_step()
    fz, fn = flops["zone_update"], flops["node_update"]
    step_flops = fz["total"] + fn["total"]
    step_bytes = nbytes["zone_update"] + nbytes["node_update"]
    cyc = divider_cycles(clock, repeat)
    div_bound = clock / (fz["div"] * cyc["div"] + fz["sqrt"] * cyc["sqrt"]
                         + fn["div"] * cyc["div"])
    res = {"flops": flops, "bytes": nbytes, "step_flops": step_flops,
           "step_bytes": step_bytes, "divider_cycles_per_element": cyc,
           "ceilings": {"bandwidth_Bs": bw, "clock_Hz": clock,
                        "peak_scalar_flops": cp["peak_scalar_GFs"] * 1e9,
                        "peak_simd_flops": cp["peak_simd_GFs"] * 1e9,
                        "divider_zone_steps": div_bound,
                        "bandwidth_zone_steps": bw / step_bytes,
                        "simd_zone_steps": cp["peak_simd_GFs"] * 1e9 / step_flops},
           "kernels": {}, "step": {}, "loadavg": os.getloadavg()}
    for zones in sizes:
        n, rates = kernel_rates(zones, repeat)
        res["kernels"][n] = rates
    if bench:
        for r in bench:
            if r["ranks"] == 1:
                key = "this" if os.path.realpath(r["tree"]) == os.path.realpath(ROOT) \
                    else "baseline"
                # the rate per CPU-second of the busiest rank: on a shared machine the
                # wall-clock rate mostly measures the other jobs (both are printed)
                res["step"].setdefault(str(r["zones"]), {})[key] = r["cpu_median"]
                res.setdefault("step_wall", {}).setdefault(str(r["zones"]), {})[key] = \
                    r["median"]
    return res


def print_report(res):
    c = res["ceilings"]
    fz, fn = res["flops"]["zone_update"], res["flops"]["node_update"]
    bz, bn = res["bytes"]["zone_update"], res["bytes"]["node_update"]
    print("flops per zone-step (counted from the source):")
    for name, f, b in (("zone update", fz, bz), ("node update", fn, bn)):
        print(f"  {name}: {f['total']:4d} ({f['add']} add/sub, {f['mul']} mul, {f['div']} div,"
              f" {f['sqrt']} sqrt); {b} bytes; intensity {f['total'] / b:.2f} flop/B")
    print(f"  full step: {res['step_flops']} flops, {res['step_bytes']} bytes, "
          f"{res['step_flops'] / res['step_bytes']:.2f} flop/B")
    cyc = res["divider_cycles_per_element"]
    print(f"ceilings: memory {c['bandwidth_Bs'] / 1e9:.1f} GB/s (write-allocate triad) -> "
          f"{c['bandwidth_zone_steps']:.3g} zone-steps/s; float64 peak without FMA "
          f"{c['peak_scalar_flops'] / 1e9:.1f} GF/s scalar, {c['peak_simd_flops'] / 1e9:.1f} "
          f"GF/s AVX2 -> {c['simd_zone_steps']:.3g} zone-steps/s; divide/sqrt unit "
          f"({cyc['div']:.2f} / {cyc['sqrt']:.2f} cycles per element, packed) -> "
          f"{c['divider_zone_steps']:.3g} zone-steps/s")
    print(f"{'zones':>8} {'kernel':>16} {'best /s':>10} {'median /s':>10} {'GF/s':>6} "
          f"{'GB/s':>6}")
    for n, rates in res["kernels"].items():
        for key, r in rates.items():
            kern = key.split("_")[0]
            f = (fz if kern == "zone" else fn)["total"]
            b = bz if kern == "zone" else bn
            print(f"{n:>8} {key:>16} {r['best']:>10.3e} {r['median']:>10.3e} "
                  f"{r['best'] * f / 1e9:>6.2f} {r['best'] * b / 1e9:>6.2f}")
    for n, s in res["step"].items():
        for key, rate in s.items():
            wall = res["step_wall"][n][key]
            print(f"{n:>8} {'step_' + key:>16} {rate:>10.3e} (bench_grid median per CPU-s, "
                  f"1 rank; wall {wall:.3e}): {rate * res['step_flops'] / 1e9:.2f} GF/s, "
                  f"{rate * res['step_bytes'] / 1e9:.2f} GB/s")
    print(f"load average {res['loadavg'][0]:.2f} (2 cores: > 1 means another job shared "
          f"the machine)")


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = res["ceilings"]
    fz, fn = res["flops"]["zone_update"]["total"], res["flops"]["node_update"]["total"]
    bz, bn = res["bytes"]["zone_update"], res["bytes"]["node_update"]
    ai = np.logspace(-2, 1.5, 200)
    fig, ax = plt.subplots(figsize=(10, 5))
    bw = c["bandwidth_Bs"]
    for peak, label, style in ((c["peak_simd_flops"], "AVX2 peak, no FMA", "-"),
                               (c["peak_scalar_flops"], "scalar peak, no FMA", "--")):
        ax.plot(ai, np.minimum(bw * ai, peak) / 1e9, "k" + style, lw=1)
        ax.text(ai[-1], peak / 1e9, label, ha="right", va="bottom", fontsize=8)
    ax.text(0.012, bw * 0.012 / 1e9 * 1.25, f"memory {bw / 1e9:.0f} GB/s", rotation=33,
            fontsize=8)
    ax.axhline(c["divider_zone_steps"] * fz / 1e9, color="tab:gray", ls=":", lw=1)
    ax.text(ai[0] * 1.2, c["divider_zone_steps"] * fz / 1e9, "zone update: divide/sqrt unit",
            fontsize=8, va="bottom", color="tab:gray")
    marks = {"present": "o", "reference": "s"}
    colours = {"zone": "tab:blue", "node": "tab:orange"}
    for n, rates in res["kernels"].items():
        big = int(n) >= 5e5
        for key, r in rates.items():
            kern, which = key.split("_")
            f, b = (fz, bz) if kern == "zone" else (fn, bn)
            ax.plot(f / b, r["best"] * f / 1e9, marks[which], color=colours[kern],
                    mfc=colours[kern] if big else "none",
                    label=f"{kern} update, "
                          f"{'this tree' if which == 'present' else 'reference loop'}, "
                          f"{int(n):.0e} zones")
    for n, s in res["step"].items():
        for key, rate in s.items():
            ax.plot(res["step_flops"] / res["step_bytes"], rate * res["step_flops"] / 1e9,
                    "^" if key == "this" else "v", color="tab:green",
                    mfc="tab:green" if int(n) >= 5e5 else "none",
                    label=f"full step per CPU-s ({'this tree' if key == 'this' else 'baseline'}"
                          f"), {int(n):.0e} zones")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("arithmetic intensity, flop per byte of memory traffic")
    ax.set_ylabel("float64 rate, GF/s (one core)")
    ax.set_title("Grid step kernels on one core (filled: 1e6 zones, open: 1e5)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ceilings", required=True, metavar="FILE",
                    help="JSON written by tools/stream_triad.py --json")
    ap.add_argument("--bench", metavar="FILE", help="JSON written by tools/bench_grid.py --json")
    ap.add_argument("--zones", type=float, nargs="+", default=[1e5, 1e6])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--png", metavar="FILE", help="write the roofline chart here")
    ap.add_argument("--json", metavar="FILE", help="write the numbers here")
    args = ap.parse_args(argv)
    try:
        with open(args.ceilings) as f:
            ceilings = json.load(f)
        ceilings["bandwidth"]["triad"]["write_allocate_GBs"]
        ceilings["compute"]["clock_GHz"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"roofline_grid: --ceilings {args.ceilings}: not a tools/stream_triad.py JSON "
              f"file ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    bench = None
    if args.bench:
        try:
            with open(args.bench) as f:
                bench = json.load(f)
        except (OSError, ValueError) as exc:
            print(f"roofline_grid: --bench {args.bench}: not a tools/bench_grid.py JSON file "
                  f"({exc})", file=sys.stderr)
            return 2
    if args.repeat < 1 or any(z < 16 for z in args.zones):
        print("roofline_grid: --repeat must be >= 1 and --zones >= 16", file=sys.stderr)
        return 2
    res = roofline(ceilings, bench, args.zones, args.repeat)
    print_report(res)
    if args.png:
        plot(res, args.png)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
