"""Pictures of a contact-spot snapshot that show its structure.

The grid blocks (deformed mesh), the automata as discs of their size coloured by

* ``"linked"``: the body their links reach (:mod:`hpc_mca.analysis.bodies`): lower, upper,
  welded to both, or loose: the quasi-fluid layer;
* ``"body"``: the side of the contact surface they started on (needs ``mca_contact_side``
  in the snapshot; falls back to "linked");
* ``"stress_intensity"``: von Mises stress, grid zones on the same scale (GPa or MPa);

the links between automata (thin lines) and the unlinked contacts (red; with the start
sides known, contacts inside one body are broken links, drawn thicker), the sensors
(triangles with their names) and the block boundaries. A periodic scene is drawn over its
period with the automata and links that cross the seam shown on both sides, so there is
no gap.

    >>> import xarray as xr
    >>> from hpc_mca.analysis.scene import plot_scene
    >>> snap = xr.open_dataset("output/default/snapshots/snap_000003153.nc")  # doctest: +SKIP
    >>> plot_scene(snap, color_by="linked").savefig("scene.png")             # doctest: +SKIP
"""
import numpy as np

from hpc_mca.analysis.bodies import BOTH, FREE, LOWER, NAMES, UPPER

COLOURS = {LOWER: "#4c72b0", UPPER: "#c44e52", BOTH: "#8172b3", FREE: "#f2b701"}
SIDE_COLOURS = {0: "#4c72b0", 1: "#c44e52", -1: "0.6"}
SIDE_NAMES = {0: "below the contact at the start", 1: "above the contact at the start",
              -1: "outside the contact block"}
COLOR_BY = ("linked", "body", "stress_intensity")

__all__ = ["plot_scene", "automaton_classes", "COLOR_BY"]


def automaton_classes(ds):
    """linked_body class of each automaton of a snapshot Dataset, or None without pairs."""
    from hpc_mca.analysis.bodies import default_anchors, linked_body

    if "pair_i" not in ds or "mca_gid" not in ds:
        return None
    y = ds["mca_y"].values
    anchor = (ds["mca_anchor"].values.astype(bool) if "mca_anchor" in ds else
              default_anchors(y, ds["mca_d"].values,
                              ds["mca_coupled"].values if "mca_coupled" in ds else None))
    side = ds["mca_contact_side"].values if "mca_contact_side" in ds else None
    return linked_body(ds["mca_gid"].values, ds["pair_i"].values, ds["pair_j"].values,
                       ds["pair_state"].values, anchor, side, y)


def _periodic_copies(x, period, x0, x1, margin):
    """Indices and shifted x of the items within ``margin`` of a periodic seam, drawn again
    on the other side."""
    idx, xs = [], []
    if period:
        for sel, shift in ((x > x1 - margin, -period), (x < x0 + margin, period)):
            k = np.flatnonzero(sel)
            idx.append(k)
            xs.append(x[k] + shift)
    if not idx:
        return np.zeros(0, int), np.zeros(0)
    return np.concatenate(idx), np.concatenate(xs)


def plot_scene(ds, color_by="linked", sensors=None, links=True, ax=None, title=None,
               width=10.0):
    """Map of a snapshot (a Dataset of ``snap_<step>.nc``) showing the scene's structure
    (see the module docstring). ``sensors``: the sensors Dataset, to mark their positions.
    Returns the Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from hpc_mca.analysis.plots import grid_parts, parse_interfaces
    from hpc_mca.analysis.units import pick_unit, plain_axis

    if color_by not in COLOR_BY:
        raise ValueError(f"color_by must be one of {', '.join(COLOR_BY)}, not {color_by!r}")
    x0 = float(ds.attrs.get("x_min", np.nan))
    x1 = float(ds.attrs.get("x_max", np.nan))
    y0 = float(ds.attrs.get("y_min", np.nan))
    y1 = float(ds.attrs.get("y_max", np.nan))
    if not np.isfinite([x0, x1, y0, y1]).all():
        xs = [np.nanmin(ds[f"grid{p}_x"].values) for p in grid_parts(ds)] + \
             [np.nanmax(ds[f"grid{p}_x"].values) for p in grid_parts(ds)]
        ys = [np.nanmin(ds[f"grid{p}_y"].values) for p in grid_parts(ds)] + \
             [np.nanmax(ds[f"grid{p}_y"].values) for p in grid_parts(ds)]
        if "mca_x" in ds:
            xs += [float(ds.mca_x.min()), float(ds.mca_x.max())]
            ys += [float(ds.mca_y.min()), float(ds.mca_y.max())]
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    period = (x1 - x0) if int(ds.attrs.get("periodic_x", 0)) else 0.0
    lname, fac = pick_unit(max(x1 - x0, y1 - y0), "length")
    if ax is None:
        aspect = (y1 - y0) / max(x1 - x0, 1e-300)
        fig = Figure(figsize=(width, 1.6 + (width - 2.5) * aspect), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
    fig = ax.figure
    stress = color_by == "stress_intensity"
    vals = [ds[f"grid{p}_stress_intensity"].values for p in grid_parts(ds)]
    if "mca_stress_intensity" in ds:
        vals.append(ds["mca_stress_intensity"].values)
    allv = np.concatenate([np.ravel(v) for v in vals]) if vals else np.zeros(1)
    allv = allv[np.isfinite(allv)]
    sname, sfac = pick_unit(np.percentile(allv, 99) if allv.size else 1.0, "stress")
    norm = Normalize(0.0, (np.percentile(allv, 99.5) if allv.size else 1.0) / sfac)
    cmap = "viridis"
    # a periodic grid slides across the seam: its images at -L and +L fill the period
    shifts = (-period, 0.0, period) if period else (0.0,)
    for p in grid_parts(ds):
        gx, gy = ds[f"grid{p}_x"].values, ds[f"grid{p}_y"].values
        z = ds[f"grid{p}_stress_intensity"].values
        for shift in shifts:
            if stress:
                ax.pcolormesh((gx + shift) / fac, gy / fac, np.ma.masked_invalid(z / sfac),
                              cmap=cmap, norm=norm, shading="flat", edgecolors="0.3",
                              linewidth=0.15)
            else:
                ax.pcolormesh((gx + shift) / fac, gy / fac, np.ma.masked_invalid(z * 0.0),
                              cmap="Greys", vmin=0, vmax=1, shading="flat",
                              edgecolors="0.55", linewidth=0.25)
    legend = []
    cls = automaton_classes(ds) if "mca_x" in ds else None
    if "mca_x" in ds and ds.sizes.get("automaton", 0):
        ax_, ay, ad = ds.mca_x.values, ds.mca_y.values, ds.mca_d.values
        side = ds["mca_contact_side"].values if "mca_contact_side" in ds else None
        mode = color_by if not (color_by == "body" and side is None) else "linked"
        if mode == "stress_intensity":
            colours = None
            cvals = ds["mca_stress_intensity"].values / sfac
        elif mode == "body":
            colours = np.array([SIDE_COLOURS[int(s)] for s in side], dtype=object)
            legend += [Patch(color=SIDE_COLOURS[k], label=SIDE_NAMES[k])
                       for k in (0, 1, -1) if np.any(side == k)]
        else:
            if cls is None:
                cls = np.full(ax_.size, FREE, np.int8)
            colours = np.array([COLOURS[int(c)] for c in cls], dtype=object)
            legend += [Patch(color=COLOURS[k], label=f"{NAMES[k]} ({int(np.sum(cls == k))})")
                       for k in (LOWER, UPPER, BOTH, FREE) if np.any(cls == k)]
        k, xs = _periodic_copies(ax_, period, x0, x1, ad.max() if ad.size else 0.0)
        px = np.concatenate([ax_, xs])
        py = np.concatenate([ay, ay[k]])
        pd = np.concatenate([ad, ad[k]])
        coll = EllipseCollection(pd / fac, pd / fac, np.zeros_like(pd), units="xy",
                                 offsets=np.column_stack([px, py]) / fac,
                                 offset_transform=ax.transData, linewidths=0.2,
                                 edgecolors="0.2", alpha=0.85, zorder=2)
        if colours is None:
            coll.set_array(np.concatenate([cvals, cvals[k]]))
            coll.set_cmap(cmap)
            coll.set_norm(norm)
        else:
            coll.set_facecolor(list(np.concatenate([colours, colours[k]])))
        ax.add_collection(coll)
        if links and "pair_i" in ds:
            gid = ds.mca_gid.values
            index = np.full(int(max(gid.max(), ds.pair_i.values.max(initial=0),
                                    ds.pair_j.values.max(initial=0))) + 1, -1)
            index[gid] = np.arange(gid.size)
            i, j = index[ds.pair_i.values], index[ds.pair_j.values]
            st = ds.pair_state.values
            ok = (i >= 0) & (j >= 0)
            i, j, st = i[ok], j[ok], st[ok]
            xi, xj = ax_[i], ax_[j]
            if period:                               # minimum image across the seam
                xj = xi + (xj - xi) - period * np.round((xj - xi) / period)
            segs = np.stack([np.column_stack([xi, ay[i]]), np.column_stack([xj, ay[j]])],
                            axis=1) / fac
            # broken links: contacts between automata that started on the same side
            broken = ((st == 0) & (side[i] == side[j]) & (side[i] >= 0)) if side is not None \
                else np.zeros(st.size, dtype=bool)
            n_links, n_broken = int(np.sum(st == 1)), int(broken.sum())
            n_contacts = int(np.sum(st == 0)) - n_broken
            if period:                               # the other half of a seam pair
                over = (xj > x1) | (xj < x0)
                segs = np.concatenate([segs, segs[over] - np.sign(xj[over] - x0)[:, None, None]
                                       * np.array([period / fac, 0.0])])
                st = np.concatenate([st, st[over]])
                broken = np.concatenate([broken, broken[over]])
            lk = st == 1
            ax.add_collection(LineCollection(segs[lk], colors="k", linewidths=0.5, alpha=0.8,
                                             zorder=3))
            ct = (st == 0) & ~broken
            ax.add_collection(LineCollection(segs[ct], colors="tab:red", linewidths=0.6,
                                             zorder=3))
            legend += [Line2D([], [], color="k", lw=0.6, label=f"links ({n_links})"),
                       Line2D([], [], color="tab:red", lw=0.8,
                              label=f"contacts ({n_contacts})")]
            if broken.any():
                ax.add_collection(LineCollection(segs[broken], colors="tab:orange",
                                                 linewidths=1.2, zorder=3))
                legend.append(Line2D([], [], color="tab:orange", lw=1.2,
                                     label=f"broken links ({n_broken})"))
    for (sx0, sy0, sx1, sy1) in parse_interfaces(ds.attrs.get("interfaces", "")):
        ax.plot([sx0 / fac, sx1 / fac], [sy0 / fac, sy1 / fac], color="tab:cyan", lw=1.2,
                ls="--", zorder=5)
    if ds.attrs.get("interfaces"):
        legend.append(Line2D([], [], color="tab:cyan", lw=1.0, ls="--",
                             label="block boundaries"))
    if sensors is not None and sensors.sizes.get("sensor", 0):
        names = [str(n) for n in sensors["sensor"].values]
        sx, sy = sensors["x"].values, sensors["y"].values
        ax.plot(sx / fac, sy / fac, ls="none", marker="v", ms=7, mfc="w", mec="k", zorder=6)
        for n, a, b in zip(names, sx, sy):
            ax.annotate(n, (a / fac, b / fac), xytext=(5, 3), textcoords="offset points",
                        fontsize=7, zorder=6,
                        bbox=dict(boxstyle="round,pad=0.1", fc="w", ec="none", alpha=0.75))
        legend.append(Line2D([], [], ls="none", marker="v", mfc="w", mec="k",
                             label="sensors"))
    if stress:
        from matplotlib.cm import ScalarMappable
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, pad=0.01, fraction=0.03,
                     label=f"stress intensity ({sname})", extend="max")
    ax.set_xlim(x0 / fac, x1 / fac)
    ax.set_ylim(y0 / fac, y1 / fac)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({lname})")
    ax.set_ylabel(f"y ({lname})")
    plain_axis(ax)
    t = float(ds.attrs.get("time", np.nan))
    tname, tfac = pick_unit(t, "time")
    what = {"linked": "automata by the body their links reach", "body": "automata by body",
            "stress_intensity": "stress intensity"}[color_by]
    ax.set_title(title or f"{ds.attrs.get('job_name', '')}: {what}, t = {t / tfac:.3g} "
                          f"{tname} (step {int(ds.attrs.get('step', 0))})", fontsize=10)
    if legend:
        ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.12 if
                  not stress else -0.14), ncol=min(4, len(legend)), fontsize=7,
                  frameon=False)
    return fig
