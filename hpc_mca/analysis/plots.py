"""Pictures of a run: wave-field maps of the snapshots and seismograms of the sensors (PNG).

Needs matplotlib (the ``plot`` extra: ``pip install 'hpc_mca[plot]'``); the Agg backend is
used, so no display is needed.

    hpc-mca plot RUN_DIR [--component vmag|vx|vy] [--out DIR]

or from Python, on a run directory or on xarray objects:

    >>> from hpc_mca.analysis.plots import plot_run, plot_snapshot
    >>> plot_run("output/lamb_grid", "output/lamb_grid/plots", component="vy")  # doctest: +SKIP
    >>> import xarray as xr
    >>> ds = xr.open_dataset("output/lamb_grid/snapshots/snap_000000422.nc")    # doctest: +SKIP
    >>> fig = plot_snapshot(ds, component="vx")                                 # doctest: +SKIP

Maps: the grid zones (a ``pcolormesh`` on the deformed node positions, each zone coloured by
the mean of its four node velocities) and the automata (filled circles of their true size)
share one colour scale. ``vx`` / ``vy`` use a diverging map centred on 0, ``vmag`` = |v| a
sequential one; the limit is a robust percentile of |value| over the moving part of the field
so that the spike at a source does not wash out the wave fronts. Material interfaces (the
snapshot attribute ``interfaces`` = ``"x0,y0,x1,y1;..."``) are drawn as line segments.
"""
import glob
import os
import re

import numpy as np

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

COMPONENTS = {
    # component: (colour-bar label, colour map, symmetric about 0)
    "vmag": ("|v| (m/s)", "inferno", False),
    "vx": ("$v_x$ (m/s)", "RdBu_r", True),
    "vy": ("$v_y$ (m/s)", "RdBu_r", True),
}
PERCENTILE = 99.5           # of |value| over the moving zones/automata: the colour limit
MOVING_FRACTION = 1e-4      # a value counts as moving above this fraction of the maximum
_GRID_VAR = re.compile(r"^grid(\d+)_x$")


# ---------------------------------------------------------------------------------- data

def _component(vx, vy, component):
    if component == "vx":
        return np.asarray(vx, dtype=float)
    if component == "vy":
        return np.asarray(vy, dtype=float)
    if component == "vmag":
        return np.hypot(vx, vy)
    raise ValueError(f"component must be one of {', '.join(COMPONENTS)}, not {component!r}")


def grid_parts(ds):
    """Indices of the grid parts a snapshot dataset holds."""
    return sorted(int(m.group(1)) for name in ds.variables
                  if (m := _GRID_VAR.match(str(name))))


def grid_zone_field(ds, part, component="vmag"):
    """Node positions and zone values of grid part ``part`` of a snapshot.

    Returns ``(x, y, c)``: node positions (ni, nj) and the masked zone values (ni-1, nj-1)
    of ``component`` from the mean of each zone's four node velocities; zones that do not
    exist (NaN stress in the snapshot) are masked.
    """
    g = f"grid{part}_"
    x = np.asarray(ds[g + "x"].values, dtype=float)
    y = np.asarray(ds[g + "y"].values, dtype=float)
    vx = np.asarray(ds[g + "vx"].values, dtype=float)
    vy = np.asarray(ds[g + "vy"].values, dtype=float)

    def zone_mean(a):
        return 0.25 * (a[:-1, :-1] + a[1:, :-1] + a[:-1, 1:] + a[1:, 1:])

    c = _component(zone_mean(vx), zone_mean(vy), component)
    absent = ~np.isfinite(c)
    for name in ("stress_intensity", "pressure"):
        if g + name in ds.variables:
            z = np.asarray(ds[g + name].values, dtype=float)
            if z.shape == c.shape:
                absent |= ~np.isfinite(z)
            break
    return x, y, np.ma.masked_array(c, mask=absent)


def automata_field(ds, component="vmag"):
    """``(x, y, d, c)`` of the automata of a snapshot (finite ones), or None if it has none."""
    if "mca_x" not in ds.variables or ds["mca_x"].size == 0:
        return None
    x = np.asarray(ds["mca_x"].values, dtype=float)
    y = np.asarray(ds["mca_y"].values, dtype=float)
    d = np.asarray(ds["mca_d"].values, dtype=float)
    c = _component(np.asarray(ds["mca_vx"].values, dtype=float),
                   np.asarray(ds["mca_vy"].values, dtype=float), component)
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(d)
    return x[ok], y[ok], d[ok], c[ok]


def parse_interfaces(text):
    """Segments ``[(x0, y0, x1, y1), ...]`` from the ``interfaces`` attribute text."""
    segs = []
    for item in str(text or "").split(";"):
        item = item.strip()
        if not item:
            continue
        vals = [float(v) for v in item.split(",")]
        if len(vals) != 4:
            raise ValueError(f"interface segment {item!r}: expected x0,y0,x1,y1")
        segs.append(tuple(vals))
    return segs


def colour_limits(values, component, percentile=PERCENTILE):
    """``(vmin, vmax)`` for ``component`` from the values of all zones and automata.

    The limit is the ``percentile`` of |value| over the moving values (above
    MOVING_FRACTION of the maximum), so the picture keeps its contrast whether the waves
    fill the domain or a small part of it, and a source spike saturates instead of
    setting the scale. Symmetric (-L, L) for vx / vy, (0, L) for vmag.
    """
    a = np.abs(np.concatenate([np.ravel(np.ma.filled(np.ma.asarray(v, dtype=float), np.nan))
                               for v in values]) if values else np.zeros(0))
    a = a[np.isfinite(a)]
    lim = 0.0
    if a.size:
        amax = float(a.max())
        moving = a[a > MOVING_FRACTION * amax]
        if moving.size:
            lim = float(np.percentile(moving, percentile))
    if not lim > 0:
        lim = 1.0
    return (-lim, lim) if COMPONENTS[component][2] else (0.0, lim)


def _attr(ds, name, default=None):
    return ds.attrs.get(name, default)


# ---------------------------------------------------------------------------------- maps

def _new_figure(**kw):
    """A Figure on the Agg canvas, outside pyplot (no display, no global figure list)."""
    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def _figure_for_extent(xmin, xmax, ymin, ymax, width=10.0):
    lx, ly = max(xmax - xmin, 1e-30), max(ymax - ymin, 1e-30)
    aspect = min(max(ly / lx, 0.15), 3.0)
    plot_w = width - 1.9                          # room for the y labels and colour bar
    return _new_figure(figsize=(width, plot_w * aspect + 1.0))


def _snapshot_job(ds, job):
    """The Job of a snapshot: ``job`` (Job or TOML text) or its ``job_text``; None if none
    parses."""
    from hpc_mca.analysis.jobinfo import as_job
    from hpc_mca.config import JobError

    src = job if job is not None else ds.attrs.get("job_text")
    if not src:
        return None
    try:
        return as_job(src)
    except (JobError, TypeError):
        return None


def plot_snapshot(ds, component="vmag", ax=None, percentile=PERCENTILE, cmap=None,
                  interfaces=None, sensors=None, job=None, fronts=True):
    """Wave-field map of one snapshot: grid zones and automata on one colour scale.

    ds : xarray.Dataset of a snapshot file (or its path)
    component : "vmag" (|v|), "vx" or "vy"
    ax : axes to draw into (a new figure otherwise)
    interfaces : segments to draw instead of the snapshot's ``interfaces`` attribute
    sensors : xarray.Dataset of ``sensors.nc``: mark the sensor positions (triangles)
    job : the run's job (Job or TOML text; default the snapshot's ``job_text``): with
        ``fronts``, the wave fronts of its surface loads (P, S, head, Rayleigh, from the
        analytic speeds: :mod:`hpc_mca.analysis.fronts`) are drawn and labelled
    Axes in the length unit of the domain (mm for a laboratory model, nm for a contact
    spot), the time in the title likewise. Returns the matplotlib Figure (on the Agg
    canvas: ``fig.savefig("map.png")``).
    """
    if isinstance(ds, (str, os.PathLike)):
        import xarray as xr

        with xr.open_dataset(ds) as opened:
            return plot_snapshot(opened.load(), component, ax, percentile, cmap, interfaces,
                                 sensors, job, fronts)
    from hpc_mca.analysis.units import pick_unit, plain_axis
    label, default_cmap, _ = COMPONENTS.get(component, (None, None, None))
    if label is None:
        _component(0.0, 0.0, component)            # raises the ValueError
    cmap = cmap or default_cmap

    grids = [grid_zone_field(ds, p, component) for p in grid_parts(ds)]
    auto = automata_field(ds, component)
    values = [g[2] for g in grids] + ([auto[3]] if auto is not None else [])
    vmin, vmax = colour_limits(values, component, percentile)
    norm = Normalize(vmin=vmin, vmax=vmax)

    # extent of everything drawn
    xs, ys = [], []
    for x, y, _ in grids:
        xs += [np.nanmin(x), np.nanmax(x)]
        ys += [np.nanmin(y), np.nanmax(y)]
    if auto is not None and auto[0].size:
        r = 0.5 * auto[2]
        xs += [np.min(auto[0] - r), np.max(auto[0] + r)]
        ys += [np.min(auto[1] - r), np.max(auto[1] + r)]
    if not xs:
        xs, ys = [0.0, 1.0], [0.0, 1.0]
    xmin, xmax, ymin, ymax = min(xs), max(xs), min(ys), max(ys)

    if "x_min" in ds.attrs:                  # the domain, when the snapshot says it
        xmin, xmax = float(ds.attrs["x_min"]), float(ds.attrs["x_max"])
        ymin, ymax = float(ds.attrs["y_min"]), float(ds.attrs["y_max"])
    period = (xmax - xmin) if int(ds.attrs.get("periodic_x", 0)) else 0.0
    lname, fac = pick_unit(max(xmax - xmin, ymax - ymin), "length")
    if ax is None:
        fig = _figure_for_extent(xmin, xmax, ymin, ymax)
        ax = fig.add_subplot(1, 1, 1)
    fig = ax.figure

    mappable = None
    for x, y, c in grids:
        for shift in ((-period, 0.0, period) if period else (0.0,)):
            mappable = ax.pcolormesh((x + shift) / fac, y / fac, c, cmap=cmap, norm=norm,
                                     shading="flat", edgecolors="none", antialiased=False,
                                     zorder=1)
    if auto is not None and auto[0].size:
        x, y, d, c = auto
        if period:                           # the automata across the seam, on both sides
            from hpc_mca.analysis.scene import _periodic_copies

            k, xs = _periodic_copies(x, period, xmin, xmax, d.max())
            x, y, d, c = (np.concatenate([x, xs]), np.concatenate([y, y[k]]),
                          np.concatenate([d, d[k]]), np.concatenate([c, c[k]]))
        x, y, d = x / fac, y / fac, d / fac
        coll = EllipseCollection(d, d, np.zeros_like(d), units="xy",
                                 offsets=np.column_stack([x, y]),
                                 offset_transform=ax.transData,
                                 cmap=cmap, norm=norm, linewidths=0, antialiased=False,
                                 zorder=2)
        coll.set_array(c)
        ax.add_collection(coll)
        mappable = mappable or coll

    the_job = _snapshot_job(ds, job)
    if interfaces is None and the_job is not None:   # the job's block boundaries
        from hpc_mca.io.snapshots import scene_geometry

        interfaces = scene_geometry({}, {"job": the_job})[2]
    segs = parse_interfaces(_attr(ds, "interfaces")) if interfaces is None else interfaces
    line_colour = "k" if COMPONENTS[component][2] else "#39d0ff"
    for i, (x0, y0, x1, y1) in enumerate(segs):
        ax.plot([x0 / fac, x1 / fac], [y0 / fac, y1 / fac], color=line_colour, lw=1.2,
                ls="--", zorder=3, label="interface" if i == 0 else None)
        xmin, xmax = min(xmin, x0, x1), max(xmax, x0, x1)
        ymin, ymax = min(ymin, y0, y1), max(ymax, y0, y1)
    t = float(_attr(ds, "time", np.nan))
    if fronts and the_job is not None and np.isfinite(t):
        from hpc_mca.analysis.fronts import draw_fronts

        draw_fronts(ax, the_job, t, fac, colour="k" if COMPONENTS[component][2] else "w")
    if sensors is not None and sensors.sizes.get("sensor", 0):
        _, sx, sy = _sensor_meta(sensors)
        sx, sy = sx / fac, sy / fac
        ax.plot(sx, sy, ls="none", marker="v", ms=6, mfc="k" if line_colour != "k" else "w",
                mec="w" if line_colour != "k" else "k", mew=0.8, zorder=4, label="sensors",
                clip_on=False)
    if segs or (sensors is not None and sensors.sizes.get("sensor", 0)):
        ax.legend(loc="lower right", fontsize=8, framealpha=0.8)

    ax.set_xlim(xmin / fac, xmax / fac)
    ax.set_ylim(ymin / fac, ymax / fac)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({lname})")
    ax.set_ylabel(f"y ({lname})")
    plain_axis(ax)
    ax.set_facecolor("0.85")             # where there is no material
    step = _attr(ds, "step")
    name = _attr(ds, "job_name", "")
    what = {"vmag": "|v|", "vx": "$v_x$", "vy": "$v_y$"}[component]
    tname, tfac = pick_unit(t, "time")
    title = f"{name}: {what} at t = {t / tfac:.3g} {tname}"
    if step is not None:
        title += f" (step {int(step)})"
    ax.set_title(title.lstrip(": "), pad=14)
    if mappable is None:                 # nothing to colour: keep a colour bar anyway
        mappable = ScalarMappable(norm=norm, cmap=cmap)
    extend = "both" if COMPONENTS[component][2] else "max"
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    cax = make_axes_locatable(ax).append_axes("right", size="3%", pad=0.12)
    fig.colorbar(mappable, cax=cax, label=label, extend=extend)
    return fig


# ---------------------------------------------------------------------------- sensors

def _sensor_meta(sensors):
    n = sensors.sizes["sensor"]
    if "sensor" in sensors.coords and sensors["sensor"].dtype.kind in "OUS":
        names = [str(v) for v in sensors["sensor"].values]
    elif "sensor_name" in sensors:
        names = [str(v) for v in sensors["sensor_name"].values]
    else:
        names = [f"sensor {s}" for s in range(n)]
    x = np.asarray(sensors["x"].values, dtype=float) if "x" in sensors else np.zeros(n)
    y = np.asarray(sensors["y"].values, dtype=float) if "y" in sensors else np.zeros(n)
    return names, x, y


def _title(sensors, what):
    name = sensors.attrs.get("job_name", "")
    return f"{name}: {what}" if name else what


def plot_seismograms(sensors, components=("vx", "vy")):
    """One panel per sensor: the velocity components against time (in the unit the
    record's span calls for: µs for a laboratory model, ns for a contact spot).

    sensors : xarray.Dataset of ``sensors.nc`` (dims time, sensor). Returns the Figure.
    """
    from hpc_mca.analysis.units import pick_unit, plain_axis

    n = sensors.sizes["sensor"]
    names, x, y = _sensor_meta(sensors)
    t = np.asarray(sensors["time"].values, dtype=float)
    tname, tfac = pick_unit(t[-1] - t[0] if t.size else 0.0, "time")
    lname, lfac = pick_unit(max(np.ptp(x), np.ptp(y), np.abs(x).max(), np.abs(y).max())
                            if n else 0.0, "length")
    t_us = t / tfac
    panel_h = 1.7 if n <= 12 else max(0.6, 20.0 / n)
    fig = _new_figure(figsize=(10, 0.9 + panel_h * n))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)
    colours = {"vx": "tab:blue", "vy": "tab:red"}
    for s, ax in enumerate(axes[:, 0]):
        for comp in components:
            v = np.asarray(sensors[comp].values[:, s], dtype=float)
            ax.plot(t_us, v, lw=0.9, color=colours.get(comp), label=f"$v_{comp[1:]}$")
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_ylabel("v (m/s)")
        plain_axis(ax)
        ax.text(0.01, 0.93, f"{names[s]}  (x = {x[s] / lfac:.4g} {lname}, "
                f"y = {y[s] / lfac:.4g} {lname})",
                transform=ax.transAxes, va="top", fontsize=9,
                bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1))
        ax.grid(True, lw=0.3, alpha=0.5)
        if s == 0:
            ax.legend(loc="upper right", fontsize=8, ncol=len(components))
    axes[-1, 0].set_xlabel(f"t ({tname})")
    if t_us.size:
        axes[-1, 0].set_xlim(t_us.min(), t_us.max())
    fig.suptitle(_title(sensors, "sensor records"))
    fig.tight_layout()
    return fig


def plot_record_section(sensors, components=("vx", "vy")):
    """Record section: each trace normalised to its peak and drawn at its sensor's distance
    from the first sensor (one panel per component, time in µs). Returns the Figure."""
    from hpc_mca.analysis.units import pick_unit, plain_axis

    names, x, y = _sensor_meta(sensors)
    n = len(names)
    dist = np.hypot(x - x[0], y - y[0])
    lname, lfac = pick_unit(dist.max() if n else 0.0, "length")
    dist_mm = dist / lfac
    t = np.asarray(sensors["time"].values, dtype=float)
    tname, tfac = pick_unit(t[-1] - t[0] if t.size else 0.0, "time")
    t_us = t / tfac
    gaps = np.diff(np.unique(np.round(dist_mm, 9)))
    span = float(dist_mm.max() - dist_mm.min()) if n else 0.0
    if gaps.size:
        scale = 0.45 * max(float(gaps.min()), 0.15 * span / max(n - 1, 1))
    else:
        scale = 1.0
    fig = _new_figure(figsize=(6 * len(components), 4.6 + 0.45 * n))
    axes = fig.subplots(1, len(components), sharey=True, squeeze=False)
    for ax, comp in zip(axes[0], components):
        for s in range(n):
            v = np.asarray(sensors[comp].values[:, s], dtype=float)
            peak = np.nanmax(np.abs(v)) if np.isfinite(v).any() else 0.0
            w = v / peak if peak > 0 else np.zeros_like(v)
            trace = dist_mm[s] + scale * w
            ax.plot(t_us, trace, color="k", lw=0.7)
            ax.fill_between(t_us, dist_mm[s], trace, where=w > 0, color="k", alpha=0.35,
                            lw=0, interpolate=True)
            ax.annotate(names[s], (1.0, dist_mm[s]), xycoords=("axes fraction", "data"),
                        xytext=(3, 0), textcoords="offset points", va="center", fontsize=8)
        ax.set_title(f"$v_{comp[1:]}$ (each trace normalised to its peak)")
        ax.set_xlabel(f"t ({tname})")
        plain_axis(ax)
        ax.grid(True, lw=0.3, alpha=0.5)
        if t_us.size:
            ax.set_xlim(t_us.min(), t_us.max())
    axes[0, 0].set_ylabel(f"distance from {names[0] if n else 'first sensor'} ({lname})")
    axes[0, 0].set_ylim(dist_mm.min() - 1.3 * scale, dist_mm.max() + 1.3 * scale)
    fig.suptitle(_title(sensors, "record section"))
    fig.tight_layout()
    return fig


# -------------------------------------------------------------------------------- runs

def _save(fig, path, dpi):
    fig.savefig(path, dpi=dpi, bbox_inches="tight", pad_inches=0.08)
    return path


def plot_run(run_dir, out_dir=None, component="vmag", dpi=120):
    """Write the PNGs of a run directory; returns the paths written.

    * ``map_<component>_<step>.png`` for each ``snapshots/snap_*.nc`` (with the wave fronts
      of the job's surface loads, when it has any);
    * for snapshots with automata and their pairs (a contact spot): ``scene_linked_<step>.png``
      (automata by the body their links reach: the quasi-fluid layer), and
      ``scene_stress_<step>.png`` (stress intensity of zones and automata);
    * ``seismograms.png`` and ``record_section.png`` from ``sensors.nc``.

    What is absent (no snapshots, no sensors file, no sensors in it) is skipped.
    out_dir defaults to ``RUN_DIR/plots``.
    """
    import xarray as xr

    from hpc_mca.analysis.run import open_sensors
    from hpc_mca.analysis.scene import plot_scene

    if component not in COMPONENTS:
        raise ValueError(f"component must be one of {', '.join(COMPONENTS)}, "
                         f"not {component!r}")
    out_dir = out_dir or os.path.join(run_dir, "plots")
    written = []
    snaps = sorted(glob.glob(os.path.join(run_dir, "snapshots", "snap_*.nc")))
    sensors_path = os.path.join(run_dir, "sensors.nc")
    sensors = open_sensors(sensors_path) if os.path.exists(sensors_path) else None
    job_text = None
    if os.path.exists(os.path.join(run_dir, "job.toml")):
        with open(os.path.join(run_dir, "job.toml")) as f:
            job_text = f.read()
    if snaps or sensors is not None:
        os.makedirs(out_dir, exist_ok=True)
    for path in snaps:
        with xr.open_dataset(path) as ds:
            ds = ds.load()
        stem = os.path.basename(path)[len("snap_"):-len(".nc")]
        fig = plot_snapshot(ds, component=component, sensors=sensors, job=job_text)
        written.append(_save(fig, os.path.join(out_dir, f"map_{component}_{stem}.png"), dpi))
        if "pair_i" in ds and (bool(np.any(ds["pair_state"].values == 0))
                               or "mca_contact_side" in ds):
            for how, tag in (("linked", "linked"), ("stress_intensity", "stress")):
                written.append(_save(plot_scene(ds, how, sensors=sensors),
                                     os.path.join(out_dir, f"scene_{tag}_{stem}.png"), dpi))
    if sensors is not None:
        if sensors.sizes.get("sensor", 0) > 0 and sensors.sizes.get("time", 0) > 0:
            written.append(_save(plot_seismograms(sensors),
                                 os.path.join(out_dir, "seismograms.png"), dpi))
            written.append(_save(plot_record_section(sensors),
                                 os.path.join(out_dir, "record_section.png"), dpi))
    return written
