#!/usr/bin/env python
"""Where each method becomes unstable: Courant factor x automaton/grid size ratio.

    python tools/stability_map.py                 # full sweep, writes stability_map.{csv,png}
    python tools/stability_map.py --quick         # a coarse sweep (about a minute)
    python tools/stability_map.py --only "hybrid hex_x" "hybrid sub-stepped" \
        --merge docs/stability_map.csv --out docs/stability_map   # redo some rows only

For each method (grid, MCA, hybrid grid/MCA with automata d = h/N, square or hex_x packing,
and the hybrid with the automata sub-stepped, ``[mca] substeps = N``) and each Courant
factor C, a small periodic box starts from white-noise velocities (which excite the highest
mode) and runs a fixed number of steps through the normal engine; "unstable" means the run
stopped on the energy-growth (or non-finite / inverted / overlap) check, "stable" that it
finished with the energy bounded. C multiplies the stable step of each method: h/c_p for
the grid, min(d/c_p, dt_rot) for the automata (docs/theory.md#automata-stable-time-step, #grid-stable-time-step; with sub-steps the
grid step is N times that), so C = 1 is the theoretical limit of all; jobs may ask for at
most 1.0 (grid only) or 0.8 (with automata). The hex joint (hex_x rows on the interface)
keeps the automata's limit (stable at 0.95, stopped at 1.0); sub-stepped joints are stable
up to 0.95 (N = 2) and 0.75 (N = 3 and 4, unstable at 0.8), which is why a job with a
sub-stepped joint and substeps >= 3 may ask for at most time.courant = 0.75
(hpc_mca.config.COURANT_LIMIT_SUBSTEPPED, tests/test_stability_map.py); the bound falls
further for N = 5 to 8 (hpc_mca.config.sections.SUBSTEP_COURANT_LIMITS: 0.7 for 5, 6;
0.55 for 7, 8). The chart marks each row's bisected limit (black) and the job-file limit
(orange): the sweep covers the sub-stepped joint for N = 2 .. 8.
"""
import argparse
import csv
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from hpc_mca.config.sections import MAX_SUBSTEPS_AT_JOINT as MAX_SUBSTEPS  # noqa: E402

H = 1e-3
STEEL = """
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = {nu}
"""


def box_job(method, n_sub, steps, nu=0.3, nx=16, ny=16, packing="square", substeps=1):
    """Job text: periodic-x box of nx x ny cells; top and bottom free. packing : of the
    automata (hex_x rows along the hybrid's horizontal interface); substeps : [mca]."""
    if method == "grid":
        blocks = [("grid", 0.0, ny * H, H)]
    elif method == "mca":
        blocks = [("mca", 0.0, ny * H, H / n_sub)]
    else:
        blocks = [("grid", 0.0, ny / 2 * H, H), ("mca", ny / 2 * H, ny * H, H / n_sub)]
    text = f"[time]\nsteps = {steps}\ncourant = 0.5\n[domain]\nperiodic_x = true\n"
    text += STEEL.format(nu=nu)
    for kind, y0, y1, cell in blocks:
        text += (f'[[blocks]]\nkind = "{kind}"\nmaterial = "steel"\nx = [0.0, {nx * H!r}]\n'
                 f"y = [{y0!r}, {y1!r}]\ncell = {cell!r}\n")
        if kind == "mca" and packing != "square":
            text += f'packing = "{packing}"\n'
    text += "[mca]\ncontacts = false\n"
    return text + (f"substeps = {substeps}\n" if substeps != 1 else "")


def probe(method, courant, n_sub=1, steps=2000, seed=1, nu=0.3, packing="square",
          substeps=1):
    """(stable?, reason) of one run from white-noise velocities at Courant factor C."""
    from hpc_mca.config import parse_job
    from hpc_mca.engine.progress import Progress
    from hpc_mca.engine.simulation import Simulation, SimulationError
    from hpc_mca.grid import layout as L
    from hpc_mca.parallel.comm import SerialWorld

    job = parse_job(box_job(method, n_sub, steps, nu, packing=packing, substeps=substeps))
    sim = Simulation(job, SerialWorld())
    sim.courant = courant                 # bypass validation: we probe beyond the limit
    rng = np.random.default_rng(seed)
    for part in sim.grid.parts:
        own = part.owned_node_slice()
        shape = part.nodes[L.N_VX, own].shape
        part.nodes[L.N_VX, own] = 1e-3 * rng.standard_normal(shape)
        part.nodes[L.N_VY, own] = 1e-3 * rng.standard_normal(shape)
    sim.grid.exchange_halos()
    if sim.mca is not None:
        a = sim.mca.sys.a
        free = a["coupled"][:sim.mca.n_owned] == 0
        n = int(free.sum())
        a["vx"][:sim.mca.n_owned][free] = 1e-3 * rng.standard_normal(n)
        a["vy"][:sim.mca.n_owned][free] = 1e-3 * rng.standard_normal(n)
    try:
        sim.run(progress=Progress(1, enabled=False))
    except SimulationError as exc:
        return False, str(exc).split(":")[0]
    return True, ""


def critical_courant(method, n_sub=1, lo=0.5, hi=1.6, tol=0.01, steps=2000, **kw):
    """Bisection for the largest stable C (lo must be stable; kw: packing, substeps)."""
    if not probe(method, lo, n_sub, steps, **kw)[0]:
        return lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if probe(method, mid, n_sub, steps, **kw)[0]:
            lo = mid
        else:
            hi = mid
    return lo


def job_limit(method, n_sub, substeps):
    """The largest time.courant a job of this row may ask for (hpc_mca.config): 1.0 on the
    grid alone, 0.8 with automata, the measured bound of a sub-stepped joint for N >= 3."""
    from hpc_mca.config.sections import (COURANT_LIMIT_GRID, COURANT_LIMIT_MCA,
                                         SUBSTEP_COURANT_LIMITS)

    if method == "grid":
        return COURANT_LIMIT_GRID
    if method == "hybrid" and substeps > 1:
        return SUBSTEP_COURANT_LIMITS.get(n_sub, COURANT_LIMIT_MCA)
    return COURANT_LIMIT_MCA


def _label(method, packing, substeps):
    return method + ("" if packing == "square" else f" {packing}") + \
        (" sub-stepped" if substeps > 1 else "")


def read_rows(path):
    """Rows of a stability_map.csv; a file written before the packing / sub-step columns
    existed reads as square packing without sub-steps."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        packing = r.get("packing") or "square"
        substeps = int(r.get("substeps") or 1)
        out.append({"method": r["method"], "packing": packing, "substeps": substeps,
                    "h_over_d": int(r["h_over_d"]), "courant": float(r["courant"]),
                    "stable": int(r["stable"]), "stopped_on": r["stopped_on"],
                    "critical": float(r["critical"]),
                    "label": r.get("label") or _label(r["method"], packing, substeps)})
    return out


def sweep(cases, cs, tol):
    """Rows (one per case and Courant factor) with each case's bisected limit."""
    rows = []
    for method, n_sub, packing, substeps in cases:
        kw = dict(packing=packing, substeps=substeps)
        label = _label(method, packing, substeps)
        crit = critical_courant(method, n_sub, tol=tol, **kw)
        for c in cs:
            ok, why = probe(method, c, n_sub, **kw)
            rows.append({"method": method, "packing": packing, "substeps": substeps,
                         "h_over_d": n_sub, "courant": c, "stable": int(ok),
                         "stopped_on": why, "critical": crit, "label": label})
            print(f"{label:22s} N={n_sub} C={c:.2f} {'stable' if ok else 'UNSTABLE'} "
                  f"{why}", flush=True)
        print(f"{label:22s} N={n_sub}: critical C = {crit:.3f}", flush=True)
    return rows


def chart(rows, path):
    """stable (o) / unstable (x) per row and Courant factor, the bisected limit (black bar)
    and the job-file limit of the row (orange bar)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    keys = list(dict.fromkeys((r["label"], r["h_over_d"]) for r in rows))
    fig = Figure(figsize=(7.5, 1.8 + 0.3 * len(keys)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    labels = []
    for y, (label, n_sub) in enumerate(keys):
        sel = [r for r in rows if r["label"] == label and r["h_over_d"] == n_sub]
        labels.append(f"{label}, h/d = {n_sub}" if label != "grid" else "grid")
        for r in sel:
            ax.plot(r["courant"], y, "o" if r["stable"] else "x",
                    color="tab:green" if r["stable"] else "tab:red", ms=6)
        ax.plot([sel[0]["critical"]] * 2, [y - 0.35, y + 0.35], "k-", lw=2,
                label="bisected limit" if y == 0 else None)
        lim = job_limit(sel[0]["method"], n_sub, int(sel[0]["substeps"]))
        ax.plot([lim] * 2, [y - 0.35, y + 0.35], "-", color="tab:orange", lw=2,
                label="job-file limit" if y == 0 else None)
    ax.axvline(0.5, color="tab:blue", ls="--", lw=1, label="default C = 0.5")
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("Courant factor C (x the method's stable step)")
    ax.set_title("stable (o) / unstable (x) from white noise, 2000 steps", fontsize=10)
    height = fig.get_figheight()
    fig.legend(loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.35 / height, 1, 1))         # room for the legend (inches)
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="stability_map")
    ap.add_argument("--only", nargs="+", metavar="LABEL",
                    help="sweep only the rows with these labels (e.g. 'hybrid hex_x' "
                         "'hybrid sub-stepped'); with --merge the others come from a CSV")
    ap.add_argument("--merge", metavar="CSV",
                    help="keep the rows of an earlier sweep that this one does not redo")
    args = ap.parse_args()
    cs = [0.5, 0.8, 0.95, 1.05, 1.2] if args.quick else list(np.round(np.arange(0.5, 1.41, 0.05), 3))
    ratios = [1, 2] if args.quick else [1, 2, 3]
    cases = [("grid", 1, "square", 1)]
    for method, packing in (("mca", "square"), ("mca", "hex_x"), ("hybrid", "square"),
                            ("hybrid", "hex_x")):
        cases += [(method, n, packing, 1) for n in ratios]
    # the sub-stepped joint for every N a job may ask for (d = h/N, substeps = N)
    cases += [("hybrid", n, "square", n)
              for n in ([2] if args.quick else range(2, MAX_SUBSTEPS + 1))]
    if args.only:
        unknown = set(args.only) - {_label(m, p, s) for m, _, p, s in cases}
        if unknown:
            ap.error(f"--only: unknown row label(s) {sorted(unknown)}")
        cases = [c for c in cases if _label(c[0], c[2], c[3]) in args.only]
    rows = sweep(cases, cs, 0.05 if args.quick else 0.01)
    if args.merge:
        done = {(r["label"], r["h_over_d"]) for r in rows}
        rows = [r for r in read_rows(args.merge) if (r["label"], r["h_over_d"]) not in done] \
            + rows
    with open(args.out + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        chart(rows, args.out + ".png")
    except ImportError:
        print("matplotlib missing: no chart")
        return
    print(f"wrote {args.out}.csv, {args.out}.png")


if __name__ == "__main__":
    main()
