"""Make the method's figures in docs/ from small runs (a few minutes of one core in all).

    python tools/analysis_figures.py [--out docs] [--work /tmp/hpc_mca_figures]
                                     [--only compare lamb friction]

* ``friction_scene.png``: the embedded default job (contact spot, 100 nm periodic) at
  1.5 ns: automata coloured by the body their links reach (the quasi-fluid layer in
  yellow) and by stress intensity, links, contacts, sensors;
* ``friction_layer.png``: the ridge / envelope / correlation analysis of the probe's v_x
  over the default job's 3 ns (running-in: the correlations are a demonstration of the
  machinery on a short run, not a result);
* ``lamb_hybrid_fronts.png``: v_y of jobs/lamb_hybrid.toml and lamb_hybrid_src_grid.toml
  (square automata) and of their hex_y twins lamb_hybrid_hex.toml and
  lamb_hybrid_hex_src_grid.toml (symmetric and shifted source) on a coarser copy
  (h = d = 2 mm) at 30 µs, the interface line and the analytic P, S, head and Rayleigh fronts;
* ``friction_compare.png``: redrawn from docs/friction_compare.csv (no run needed).

Each run goes through ``hpc-mca run`` in a scratch directory.
"""
import argparse
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def _run(text, work, name):
    os.makedirs(work, exist_ok=True)
    job = os.path.join(work, f"{name}.toml")
    with open(job, "w") as f:
        f.write(text)
    out = os.path.join(work, name)
    subprocess.run([sys.executable, "-m", "hpc_mca", "run", job, "--out", out, "--overwrite"],
                   check=True, stdout=subprocess.DEVNULL)
    return out


def _coarse_lamb(name):
    with open(os.path.join(ROOT, "jobs", f"{name}.toml")) as f:
        s = f.read()
    s = s.replace("cell = 0.001", "cell = 0.002")
    s = re.sub(r"end = [0-9.e+-]+", "end = 3.05e-05", s)
    # the load keeps its three surface nodes (now 2 mm apart)
    s = re.sub(r"range = \[([-0-9.e]+), ([-0-9.e]+)\]",
               lambda m: "range = [{:.3f}, {:.3f}]".format(
                   0.5 * (float(m[1]) + float(m[2])) - 0.002,
                   0.5 * (float(m[1]) + float(m[2])) + 0.002), s)
    s = re.sub(r"snapshot_times = .*\n", "", s)
    return s.replace("sensor_interval = 1", "sensor_interval = 1\nsnapshot_times = [3e-05]")


def friction_figures(out, work):
    import glob

    import xarray as xr

    from hpc_mca.analysis.jobinfo import job_parameters
    from hpc_mca.analysis.layer import layer_analysis, plot_layer_analysis
    from hpc_mca.analysis.run import open_run
    from hpc_mca.analysis.scene import plot_scene
    from hpc_mca.cli.main import default_job_path

    with open(default_job_path()) as f:
        text = f.read()
    text = text.replace("sensor_interval = 2", "sensor_interval = 2\nsnapshot_times = [1.5e-9]")
    run_dir = _run(text, work, "default")
    run = open_run(run_dir)
    snap = sorted(glob.glob(os.path.join(run_dir, "snapshots", "snap_*.nc")))[-1]
    with xr.open_dataset(snap) as ds:
        ds = ds.load()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 13.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, height_ratios=[2.6, 1.4])
    plot_scene(ds, "linked", sensors=run.sensors, ax=ax1)
    plot_scene(ds, "stress_intensity", sensors=run.sensors, ax=ax2)
    ax2.set_ylim(42.0, 73.0)                         # the contact layer and its neighbours
    ax2.set_title(ax2.get_title() + " (the contact layer)", fontsize=10)
    fig.savefig(os.path.join(out, "friction_scene.png"), bbox_inches="tight")
    params = job_parameters(run.job_text)
    t = run.sensors.time.values
    res = layer_analysis(run.sensors, "probe", "vx", params,
                         t_start=float(t[0] + 0.3 * (t[-1] - t[0])))
    plot_layer_analysis(res, run.sensors).savefig(os.path.join(out, "friction_layer.png"),
                                                  dpi=110)
    return res


def lamb_figure(out, work):
    import glob

    import xarray as xr
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from hpc_mca.analysis.plots import plot_snapshot

    fig = Figure(figsize=(10.0, 17.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1)
    panels = [("lamb_hybrid", "square automata, load on the interface"),
              ("lamb_hybrid_src_grid", "square automata, load 2 cm into the grid"),
              ("lamb_hybrid_hex", "hex_y automata, load on the interface"),
              ("lamb_hybrid_hex_src_grid", "hex_y automata, load 2 cm into the grid")]
    for ax, (name, what) in zip(axes.flat, panels):
        text = _coarse_lamb(name)
        run_dir = _run(text, work, name)
        snap = sorted(glob.glob(os.path.join(run_dir, "snapshots", "snap_*.nc")))[-1]
        with xr.open_dataset(snap) as ds:
            ds = ds.load()
        plot_snapshot(ds, component="vy", ax=ax, job=text)
        ax.set_title(f"{name} (h = d = 2 mm), {what}: " + ax.get_title().split(": ", 1)[1],
                     fontsize=10, pad=14)
    fig.savefig(os.path.join(out, "lamb_hybrid_fronts.png"), bbox_inches="tight")


def compare_figure(out):
    from hpc_mca.analysis.variants import plot_variants

    plot_variants(os.path.join(ROOT, "docs", "friction_compare.csv"),
                  title="one contact spot modelled several ways, 40 ns per run, realisations "
                        "from random initial velocities; s.e.: standard error of the mean "
                        "over the realisations").savefig(
        os.path.join(out, "friction_compare.png"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "docs"))
    ap.add_argument("--work", default="/tmp/hpc_mca_figures")
    ap.add_argument("--only", nargs="+", choices=("compare", "lamb", "friction"),
                    default=("compare", "lamb", "friction"), help="which figures to make")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    wrote = []
    if "compare" in args.only:
        compare_figure(args.out)
        wrote.append("friction_compare.png")
    if "lamb" in args.only:
        lamb_figure(args.out, args.work)
        wrote.append("lamb_hybrid_fronts.png")
    if "friction" in args.only:
        res = friction_figures(args.out, args.work)
        for (s, a), c in res["correlations"].items():
            print(f"probe v_x {s} vs {a}: r = {c['best_r']:+.2f} at "
                  f"{c['best_lag'] * 1e9:+.3f} ns, p = {c['p_value']:.3f}")
        wrote += ["friction_scene.png", "friction_layer.png"]
    print("wrote", ", ".join(f"{args.out}/{n}" for n in wrote))


if __name__ == "__main__":
    main()
