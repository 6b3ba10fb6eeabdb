#!/usr/bin/env python
"""Model no more than the scene needs: the contact spot as hybrid (grid bodies, automata only
in the contact layer) against the same contact spot all in automata.

    python tools/friction_compare.py [--time 3e-9] [--out friction_compare]

Three variants of the short contact spot (hpc_mca/jobs/default.toml, 105 nm wide): the bodies
on a grid of h = d (N = 1) or h = 3d (N = 3, coarser away from the contact), or in automata
like the layer. Same materials, contact surface, loads and sensors; the friction force is the
force across the contact surface (tests/test_friction.py), so the measure is the same in all
three. Reported: mean friction coefficient (ratio of the mean forces after the running-in),
main spectral peak of the probe's v_x and v_y, automata / zones, steps, wall time; CSV + PNG.
"""
import argparse
import csv
import os
import re
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

D = 2.5e-9


def variant(kind, end):
    """Job text: kind = 'hybrid_N1', 'hybrid_N3' or 'all_mca'."""
    with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
        text = f.read()
    text = text.replace("end = 3.0e-9", f"end = {end!r}")
    text = text.replace('name = "default_friction_short"', f'name = "friction_{kind}"')
    text = text.replace("x = [0.0, 1.0e-7]", "x = [0.0, 1.05e-7]")
    text = text.replace("y = [0.0, 5.0e-8]", "y = [0.0, 5.25e-8]")
    text = text.replace("y = [5.0e-8, 6.5e-8]", "y = [5.25e-8, 6.75e-8]")
    text = text.replace("contact = { y = 5.75e-8,", "contact = { y = 6.0e-8,")
    text = text.replace("y = [6.5e-8, 9.0e-8]", "y = [6.75e-8, 9.0e-8]")
    h = 3 * D if kind == "hybrid_N3" else D
    blocks = re.findall(r"\[\[blocks\]\].*?(?=\n\[\[|\n\[grid\])", text, flags=re.S)
    lower, layer, upper = blocks
    if kind == "all_mca":
        merged = layer.replace("y = [5.25e-8, 6.75e-8]", "y = [0.0, 9.0e-8]")
        text = text.replace(lower + "\n", "").replace(upper + "\n", "").replace(layer, merged)
    else:
        text = text.replace(lower, lower.replace("cell = 2.5e-9", f"cell = {h!r}"))
        text = text.replace(upper, upper.replace("cell = 2.5e-9", f"cell = {h!r}"))
    return text


def run(kind, end, workdir):
    job = os.path.join(workdir, f"{kind}.toml")
    with open(job, "w") as f:
        f.write(variant(kind, end))
    out = os.path.join(workdir, kind)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "hpc_mca", "run", job, "--out", out,
                          "--overwrite"], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=ROOT))
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"{kind}: {res.stderr.strip()}")
    return out, wall


def measure(out, discard=0.3):
    import json

    import numpy as np

    from hpc_mca.analysis import open_run
    from hpc_mca.analysis.spectra import find_peaks_labelled, welch_psd

    r = open_run(out)
    ds = r.sensors
    t = ds.time.values
    keep = t > t[0] + discard * (t[-1] - t[0])
    ft = float(np.mean(ds.friction_force.values[keep]))
    fn = float(np.mean(ds.normal_force.values[keep]))
    peaks = {}
    for comp in ("vx", "vy"):
        psd = welch_psd(ds[comp].sel(sensor="probe"))
        found = find_peaks_labelled(psd, n=1)
        peaks[comp] = found[0][0] if found else float("nan")
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    return {"mu": ft / fn, "friction_force": ft, "normal_force": fn,
            "peak_vx_GHz": peaks["vx"] / 1e9, "peak_vy_GHz": peaks["vy"] / 1e9,
            "automata": s["automata"], "zones": s["zones"], "steps": s["steps"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time", type=float, default=3e-9, help="simulated time, s")
    ap.add_argument("--out", default="friction_compare")
    args = ap.parse_args()
    workdir = os.path.abspath(args.out + "_runs")
    os.makedirs(workdir, exist_ok=True)
    rows = []
    for kind in ("all_mca", "hybrid_N1", "hybrid_N3"):
        out, wall = run(kind, args.time, workdir)
        m = measure(out)
        m.update(variant=kind, wall_s=wall)
        rows.append(m)
        print(f"{kind:10s} mu = {m['mu']:.3f}  peaks vx {m['peak_vx_GHz']:.1f} GHz, vy "
              f"{m['peak_vy_GHz']:.1f} GHz  {m['automata']} automata + {m['zones']} zones, "
              f"{m['steps']} steps, {wall:.1f} s", flush=True)
    ref = rows[0]
    for r in rows[1:]:
        print(f"{r['variant']} vs all-MCA: mu {r['mu'] / ref['mu'] - 1:+.1%}, peak vy "
              f"{r['peak_vy_GHz'] / ref['peak_vy_GHz'] - 1:+.1%}, cost x{ref['wall_s'] / r['wall_s']:.2f} "
              "cheaper")
    with open(args.out + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return
    fig = Figure(figsize=(9, 3.2))
    FigureCanvasAgg(fig)
    names = [r["variant"] for r in rows]
    for k, (key, label) in enumerate((("mu", "friction coefficient"),
                                      ("peak_vy_GHz", "probe v_y main peak (GHz)"),
                                      ("wall_s", "wall time (s)"))):
        ax = fig.add_subplot(1, 3, k + 1)
        ax.bar(names, [r[key] for r in rows], color=["tab:gray", "tab:blue", "tab:green"])
        ax.set_title(label, fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(args.out + ".png", dpi=110)
    print(f"wrote {args.out}.csv, {args.out}.png")


if __name__ == "__main__":
    main()
