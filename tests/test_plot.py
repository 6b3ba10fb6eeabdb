"""Pictures of a run (hpc_mca.analysis.plots): wave-field maps and seismograms as PNG."""
import os

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from helpers import run_cli, run_inprocess            # noqa: E402

# Lamb's problem on a coarse grid (120 x 60 zones of 2.5 mm, ~10 zones per S wavelength):
# enough for the P, S, head and Rayleigh fronts to show on a map in a second of run time.
LAMB_COARSE = """
[job]
name = "lamb_plot"

[time]
end = 4.0e-5
courant = 0.5

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3

[[blocks]]
name = "half_space"
kind = "grid"
material = "steel"
x = [0.0, 0.3]
y = [-0.15, 0.0]
cell = 0.0025

[grid]
hourglass = 0.1

[[boundaries]]
side = "left"
type = "velocity"
vx = 0.0

[[boundaries]]
side = "top"
type = "traction"
range = [0.0, 0.0025]
ty = { type = "ricker", amplitude = -1.0e8, frequency = 7.0e4, delay = 1.5e-5 }

[[sensors]]
name = "surface_5cm"
x = 0.05
y = 0.0

[[sensors]]
name = "surface_10cm"
x = 0.10
y = 0.0

[output]
sensor_interval = 1
snapshot_times = [2.5e-5, 3.8e-5]
"""


def _distinct_colours(png):
    from matplotlib.image import imread

    img = imread(png)
    rgb = np.round(np.asarray(img)[..., :3] * 255).astype(np.uint32).reshape(-1, 3)
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return len(np.unique(packed)), img.shape


@pytest.fixture(scope="module")
def lamb_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lamb_plot")
    sim = run_inprocess(LAMB_COARSE, tmp)
    return sim.out_dir


def test_plot_run_lamb(lamb_run, tmp_path):
    from hpc_mca.analysis.plots import plot_run

    snaps = sorted(f for f in os.listdir(os.path.join(lamb_run, "snapshots"))
                   if f.endswith(".nc"))
    assert len(snaps) == 2
    for component in ("vmag", "vy"):
        out = tmp_path / component
        written = plot_run(lamb_run, str(out), component=component)
        names = sorted(os.path.basename(p) for p in written)
        assert names == sorted([f"map_{component}_{s[5:-3]}.png" for s in snaps]
                               + ["seismograms.png", "record_section.png"])
        for path in written:
            assert os.path.getsize(path) > 10_000, path
            n, shape = _distinct_colours(path)
            assert shape[0] > 300 and shape[1] > 500, (path, shape)
            assert n > 30, (path, n)            # not blank: wave fronts, curves, text
        maps = [p for p in written if "map_" in os.path.basename(p)]
        # a map of a wave field has a rich colour range (smooth colour ramps)
        assert min(_distinct_colours(p)[0] for p in maps) > 150


def test_cli_plot(lamb_run, tmp_path):
    out = tmp_path / "cli"
    res = run_cli(["plot", lamb_run, "--component", "vx", "--out", str(out)], timeout=120)
    assert res.returncode == 0, res.stderr
    printed = res.stdout.split()
    assert len(printed) == 4 and all(os.path.exists(p) for p in printed)
    assert any("map_vx_" in p for p in printed)


def _write_synthetic(path, n_auto_x=8, interfaces="0.0,0.0,0.010,0.0"):
    """A hybrid snapshot: a 10 x 5 zone grid below y = 0 (its top-right zone absent), a row
    block of automata (d = 1 mm, square packing) above it, and one interface line."""
    import netCDF4

    h, ni, nj = 0.001, 11, 6
    i, j = np.meshgrid(np.arange(ni), np.arange(nj), indexing="ij")
    x = i * h
    y = -0.005 + j * h
    vx = np.zeros((ni, nj))
    vy = np.where(i < 5, -1.0, 1.0) * (j / (nj - 1))      # a left/right sign pattern
    si = np.ones((ni - 1, nj - 1))
    si[-1, -1] = np.nan                                     # zone that does not exist
    ax_, ay_ = np.meshgrid((np.arange(n_auto_x) + 0.5) * h, 0.0005 + np.arange(3) * h,
                           indexing="ij")
    ax_, ay_ = ax_.ravel(), ay_.ravel()
    n = ax_.size
    with netCDF4.Dataset(path, "w") as ds:
        ds.Conventions = "CF-1.8"
        ds.format_version = 1
        ds.time = 1.5e-5
        ds.step = 42
        ds.job_name = "synthetic"
        ds.grid_parts = 1
        if interfaces is not None:
            ds.interfaces = interfaces
        ds.createDimension("grid0_i", ni)
        ds.createDimension("grid0_j", nj)
        ds.createDimension("grid0_k", ni - 1)
        ds.createDimension("grid0_l", nj - 1)
        for name, vals in (("x", x), ("y", y), ("vx", vx), ("vy", vy)):
            ds.createVariable(f"grid0_{name}", "f8", ("grid0_i", "grid0_j"))[:] = vals
        for name in ("stress_intensity", "pressure"):
            v = ds.createVariable(f"grid0_{name}", "f8", ("grid0_k", "grid0_l"),
                                  fill_value=np.nan)
            v[:] = si
        ds.createDimension("automaton", n)
        ds.createVariable("mca_gid", "i8", ("automaton",))[:] = np.arange(n)
        for name, vals in (("x", ax_), ("y", ay_), ("vx", np.zeros(n)),
                           ("vy", np.linspace(-0.5, 0.5, n)), ("d", np.full(n, h)),
                           ("stress_intensity", np.zeros(n)), ("pressure", np.zeros(n))):
            ds.createVariable(f"mca_{name}", "f8", ("automaton",))[:] = vals
    return ax_, ay_


def _pixel(fig, ax, x, y):
    """RGB (0..1) of the rendered figure at data point (x, y)."""
    fig.canvas.draw()
    buf = np.asarray(fig.canvas.buffer_rgba())
    px, py = ax.transData.transform((x, y))
    return buf[int(round(buf.shape[0] - py)), int(round(px)), :3] / 255.0


def test_combined_map_synthetic(tmp_path):
    import xarray as xr
    from matplotlib.collections import EllipseCollection, QuadMesh

    from hpc_mca.analysis.plots import plot_run, plot_snapshot

    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    path = str(run / "snapshots" / "snap_000000042.nc")
    ax_, ay_ = _write_synthetic(path)
    with xr.open_dataset(path) as ds:
        fig = plot_snapshot(ds.load(), component="vy")
    ax = fig.axes[0]
    meshes = [c for c in ax.collections if isinstance(c, QuadMesh)]
    circles = [c for c in ax.collections if isinstance(c, EllipseCollection)]
    assert len(meshes) == 1 and len(circles) == 1
    # one shared colour scale, symmetric about 0 for a component
    assert meshes[0].norm is circles[0].norm
    vmin, vmax = meshes[0].norm.vmin, meshes[0].norm.vmax
    assert vmin == -vmax and 0.4 < vmax <= 1.0
    assert meshes[0].get_array().mask.sum() == 1           # the absent zone
    # a 10 mm scene is drawn in mm (units from the data), the time in µs
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"
    lines = [ln for ln in ax.get_lines()
             if np.allclose(ln.get_xydata(), [[0.0, 0.0], [10.0, 0.0]])]
    assert len(lines) == 1                                 # the interface segment
    assert "synthetic" in ax.get_title() and "15 µs" in ax.get_title()
    # automata are drawn at their true size: the colour of the last (vy = +0.5) automaton
    # fills its disc to 0.35 d from the centre, and the colour map gives it
    want = np.asarray(circles[0].cmap(circles[0].norm(0.5)))[:3]
    for dx, dy in ((0, 0), (0.35e-3, 0), (0, -0.35e-3)):
        got = _pixel(fig, ax, (ax_[-1] + dx) / 1e-3, (ay_[-1] + dy) / 1e-3)
        assert np.allclose(got, want, atol=0.02), (dx, dy, got, want)
    # the top-right grid zone is absent: the background shows there
    assert np.allclose(_pixel(fig, ax, 9.5, -0.5), ax.get_facecolor()[:3], atol=0.02)

    written = plot_run(str(run), str(tmp_path / "plots"), component="vmag")
    assert [os.path.basename(p) for p in written] == ["map_vmag_000000042.png"]
    n, _ = _distinct_colours(written[0])
    assert n > 20


def test_skips_what_is_absent(tmp_path):
    from hpc_mca.analysis.plots import plot_run

    assert plot_run(str(tmp_path), str(tmp_path / "plots")) == []
    assert not (tmp_path / "plots").exists()
    with pytest.raises(ValueError):
        plot_run(str(tmp_path), component="speed")


def test_colour_limits_and_interfaces():
    from hpc_mca.analysis.plots import colour_limits, parse_interfaces

    rng = np.random.default_rng(1)
    field = np.concatenate([np.zeros(5000), rng.normal(0, 1e-2, 5000)])
    spiked = field.copy()
    spiked[:10] = 50.0                                     # a source spike
    lo, hi = colour_limits([spiked], "vx")
    assert lo == -hi and 0.02 < hi < 0.05                  # set by the waves, not the spike
    lo, hi = colour_limits([np.abs(spiked)], "vmag")
    assert lo == 0.0 and 0.02 < hi < 0.05
    assert colour_limits([np.zeros(10)], "vy") == (-1.0, 1.0)
    assert parse_interfaces(None) == []
    assert parse_interfaces("0,0,1,0; 1,0,1,-2") == [(0, 0, 1, 0), (1, 0, 1, -2)]
    with pytest.raises(ValueError):
        parse_interfaces("0,0,1")


def test_many_automata_render_fast(tmp_path):
    """1e5 automata (a 500 x 200 square packing) render as ONE collection (what keeps the
    render to seconds: one artist per automaton would take minutes) and show the field."""
    import xarray as xr

    from hpc_mca.analysis.plots import plot_snapshot

    d = 1e-3
    gx, gy = np.meshgrid((np.arange(500) + 0.5) * d, -(np.arange(200) + 0.5) * d,
                         indexing="ij")
    r = np.hypot(gx - 0.25, gy)
    ds = xr.Dataset(
        {"mca_x": ("automaton", gx.ravel()), "mca_y": ("automaton", gy.ravel()),
         "mca_vx": ("automaton", (np.sin(r / 0.01) * np.exp(-r / 0.1)).ravel()),
         "mca_vy": ("automaton", np.zeros(gx.size)), "mca_d": ("automaton", np.full(gx.size, d))},
        attrs={"time": 1e-5, "step": 1, "job_name": "many", "grid_parts": 0})
    from matplotlib.collections import EllipseCollection

    fig = plot_snapshot(ds, component="vx")
    colls = [c for ax in fig.axes for c in ax.collections if isinstance(c, EllipseCollection)]
    assert len(colls) == 1 and len(colls[0].get_offsets()) == gx.size
    assert sum(len(ax.patches) for ax in fig.axes) < 10        # no per-automaton patches
    fig.savefig(tmp_path / "many.png", dpi=120)
    n, _ = _distinct_colours(str(tmp_path / "many.png"))
    assert n > 100


# ------------------------------------------------------- wave fronts, contact-spot scenes

def test_wave_front_geometry_of_lamb_hybrid():
    """The fronts of jobs/lamb_hybrid.toml's load: P and S circles of c t, the head wave
    from the surface point c_p t to its tangent point on the S circle, Rayleigh at c_R t."""
    from hpc_mca.analysis.fronts import front_geometry, surface_sources
    from hpc_mca.analysis.lamb import rayleigh_speed
    from hpc_mca.config import load_job

    job = load_job(os.path.join(os.path.dirname(__file__), "..", "jobs", "lamb_hybrid.toml"))
    (xs, ys, t0, mat), = surface_sources(job)
    assert (xs, ys, t0) == (0.0, 0.0, 1.2e-5)
    tau = 2e-5
    g = front_geometry(xs, ys, tau, mat.cp, mat.cs)
    assert g["P"] == pytest.approx(mat.cp * tau) and g["S"] == pytest.approx(mat.cs * tau)
    assert g["R"][1] == pytest.approx(rayleigh_speed(mat.cp, mat.cs) * tau)
    for (a, b) in g["head"]:
        assert a[1] == 0.0 and abs(a[0]) == pytest.approx(mat.cp * tau)
        r = np.subtract(b, (xs, ys))
        assert np.hypot(*r) == pytest.approx(mat.cs * tau)     # on the S circle
        assert np.dot(r, np.subtract(a, b)) == pytest.approx(0.0, abs=1e-12)  # tangent


def _periodic_snapshot(path, shift):
    """A periodic 4 x 2 zone grid (h = 1 nm) whose nodes all moved by ``shift`` along x,
    one row of automata above it, written by write_snapshot."""
    from hpc_mca.grid import layout as L
    from hpc_mca.grid.part import PartGeometry
    from hpc_mca.io.snapshots import write_snapshot

    h = 1e-9
    g = PartGeometry(index=0, x0=0.0, y0=0.0, h=h, nxz=4, ny=2, periodic=True,
                     zone_material=np.zeros((4, 2), np.int32))
    nodes = np.zeros((4, 3, L.NODE_NF))
    nodes[..., L.N_DX] = shift
    zones = np.zeros((4, 2, L.ZONE_NF))
    zones[..., L.Z_SXX] = 1e8
    x = (np.arange(4) + 0.5) * h + shift
    n = x.size
    state = {"part0_nodes": nodes, "part0_zones": zones, "mca_a_gid": np.arange(n),
             "mca_a_x": x, "mca_a_y": np.full(n, 2.5 * h), "mca_a_vx": np.zeros(n),
             "mca_a_vy": np.zeros(n), "mca_a_d": np.full(n, h), "mca_a_sint": np.ones(n),
             "mca_a_smean": np.zeros(n), "mca_a_coupled": np.zeros(n, np.int8),
             "mca_p_gid_i": np.array([0, 1, 2, 3]), "mca_p_gid_j": np.array([1, 2, 3, 0]),
             "mca_p_state": np.array([1, 1, 0, 1], np.int8)}
    write_snapshot(str(path), state, {"time": 1e-9, "step": 1, "job_name": "seam",
                                      "geoms": [g], "domain": (0.0, 4 * h, 0.0, 3 * h)},
                   paraview=False)


@pytest.mark.parametrize("how", ["map", "scene"])
def test_no_gap_at_the_periodic_seam(tmp_path, how):
    """A periodic grid that slid by 0.4 h: the strip it left at x < 0.4 h is covered by its
    periodic image (before, the background showed there)."""
    import xarray as xr

    from hpc_mca.analysis.plots import plot_snapshot
    from hpc_mca.analysis.scene import plot_scene

    path = tmp_path / "snap.nc"
    _periodic_snapshot(path, 0.4e-9)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    fig = plot_snapshot(ds, component="vmag") if how == "map" else \
        plot_scene(ds, "stress_intensity")
    ax = fig.axes[0]
    fig.canvas.draw()
    assert ax.get_xlabel() == "x (nm)"
    bg = np.asarray(ax.get_facecolor()[:3])
    for x in (0.1, 3.9):                               # nm, both sides of the seam
        got = _pixel(fig, ax, x, 1.0)
        assert not np.allclose(got, bg, atol=0.02), (x, got)


def test_scene_counts_links_contacts_and_loose_automata(tmp_path):
    import xarray as xr

    from hpc_mca.analysis.scene import automaton_classes, plot_scene

    path = tmp_path / "snap.nc"
    _periodic_snapshot(path, 0.0)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    # no anchors named: the outer rows anchor; one row only, so all of it is anchored
    cls = automaton_classes(ds)
    assert cls.size == 4
    fig = plot_scene(ds, "linked")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "links (3)" in labels and "contacts (1)" in labels
