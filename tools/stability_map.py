#!/usr/bin/env python
"""Where each method becomes unstable: Courant factor x automaton/grid size ratio.

    python tools/stability_map.py                 # full sweep, writes stability_map.{csv,png}
    python tools/stability_map.py --quick         # a coarse sweep (about a minute)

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
(hpc_mca.config.COURANT_LIMIT_SUBSTEPPED, tests/test_stability_map.py).
"""
import argparse
import csv
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="stability_map")
    args = ap.parse_args()
    cs = [0.5, 0.8, 0.95, 1.05, 1.2] if args.quick else list(np.round(np.arange(0.5, 1.41, 0.05), 3))
    ratios = [1, 2] if args.quick else [1, 2, 3]
    rows = []
    cases = [("grid", 1, "square", 1)]
    for method, packing in (("mca", "square"), ("mca", "hex_x"), ("hybrid", "square"),
                            ("hybrid", "hex_x")):
        cases += [(method, n, packing, 1) for n in ratios]
    cases += [("hybrid", n, "square", n) for n in ratios if n > 1]
    for method, n_sub, packing, substeps in cases:
        kw = dict(packing=packing, substeps=substeps)
        label = method + ("" if packing == "square" else f" {packing}") + \
            (" sub-stepped" if substeps > 1 else "")
        crit = critical_courant(method, n_sub, tol=0.05 if args.quick else 0.01, **kw)
        for c in cs:
            ok, why = probe(method, c, n_sub, **kw)
            rows.append({"method": method, "packing": packing, "substeps": substeps,
                         "h_over_d": n_sub, "courant": c, "stable": int(ok),
                         "stopped_on": why, "critical": crit, "label": label})
            print(f"{label:22s} N={n_sub} C={c:.2f} {'stable' if ok else 'UNSTABLE'} "
                  f"{why}", flush=True)
        print(f"{label:22s} N={n_sub}: critical C = {crit:.3f}", flush=True)
    with open(args.out + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        print("matplotlib missing: no chart")
        return
    keys = list(dict.fromkeys((r["label"], r["h_over_d"]) for r in rows))
    fig = Figure(figsize=(7.5, 1.6 + 0.32 * len(keys)))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    labels = []
    for i, (label, n_sub) in enumerate(keys):
        sel = [r for r in rows if r["label"] == label and r["h_over_d"] == n_sub]
        y = i
        labels.append(f"{label}, h/d = {n_sub}" if label != "grid" else "grid")
        for r in sel:
            ax.plot(r["courant"], y, "o" if r["stable"] else "x",
                    color="tab:green" if r["stable"] else "tab:red", ms=7)
        ax.plot([sel[0]["critical"]] * 2, [y - 0.3, y + 0.3], "k-", lw=2)
    ax.axvline(0.5, color="tab:blue", ls="--", lw=1, label="default C = 0.5")
    ax.axvline(0.8, color="tab:orange", ls=":", lw=1, label="job limit with automata (0.8)")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("Courant factor C (x the method's stable step)")
    ax.set_title("stable (o) / unstable (x) from white noise; bar: bisected limit")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out + ".png", dpi=110)
    print(f"wrote {args.out}.csv, {args.out}.png")


if __name__ == "__main__":
    main()
