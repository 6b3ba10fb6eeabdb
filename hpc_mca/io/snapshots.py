"""Field snapshots: the whole domain (grid nodes and zones, automata, their pairs) at set times.

Two files per snapshot, ``snapshots/snap_<step>.nc`` (netCDF, ``xarray.open_dataset``) and
``snapshots/snap_<step>.vtkhdf`` (ParaView >= 5.12 opens it as is: File > Open).

netCDF layout (format version 2):

* per grid part p: node variables ``grid<p>_x``, ``grid<p>_y`` (present position, m),
  ``grid<p>_vx``, ``grid<p>_vy`` (m s-1) on dims (``grid<p>_i``, ``grid<p>_j``), zone
  variables ``grid<p>_stress_intensity``, ``grid<p>_pressure`` (Pa), ``grid<p>_eps_p`` on
  (``grid<p>_k``, ``grid<p>_l``), NaN where there is no zone; a periodic part repeats its
  first node column at x + L, so the mesh closes at the seam;
* automata on dim ``automaton`` (sorted by gid): ``mca_gid``, ``mca_x`` (wrapped into the
  domain when it is periodic), ``mca_y``, ``mca_vx``, ``mca_vy``, ``mca_d`` (size),
  ``mca_stress_intensity``, ``mca_pressure``, ``mca_material``, ``mca_coupled``, and when
  the engine gives them ``mca_contact_side`` (1 above the contact surface at the start,
  0 below, -1 outside the contact block) and ``mca_anchor`` (1: anchors a body);
* pairs on dim ``pair`` (linked and contact pairs, sorted by gid): ``pair_i``, ``pair_j``
  (gids), ``pair_state`` (1 linked, 0 contact);
* attributes: time (s), step, job name, number of grid parts, ``x_min``, ``x_max``,
  ``y_min``, ``y_max`` (domain, m), ``periodic_x`` (0/1), ``interfaces`` (block boundaries
  inside the domain, ``"x0,y0,x1,y1;..."``), ``job_text`` (when given), format version.

VTKHDF layout (:mod:`hpc_mca.io.vtkhdf`): blocks ``grid<p>`` (the deformed grid, quads;
point data ``velocity``, ``displacement``; cell data ``stress_intensity``, ``pressure``,
``eps_p``, ``material``), ``automata`` (vertices at the centres; point data ``velocity``,
``diameter``, ``stress_intensity``, ``pressure``, ``gid``, ``material``, ``coupled``,
``contact_side``, ``linked_to``: 0 lower body, 1 upper body, 2 both, 3 loose (the
quasi-fluid layer), -1 unknown) and ``links`` (lines between the centres of linked and
contact pairs, cell data ``state``; pairs across the periodic seam are left out).

Rank 0 writes from gathered arrays: fine for the snapshot sizes this is meant for; long runs
checkpoint through :mod:`hpc_mca.io.checkpoint` instead. Both files are written through
temporary names and renamed; a failed write raises :class:`hpc_mca.io.OutputError` and leaves
the earlier snapshots as they were.
"""
import os

import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.probe import stress_intensity
from hpc_mca.io.errors import output_error

FORMAT_VERSION = 2

__all__ = ["snapshot_path", "write_snapshot", "scene_geometry", "FORMAT_VERSION"]


def snapshot_path(out_dir, step):
    return os.path.join(out_dir, "snapshots", f"snap_{step:09d}.nc")


def _job_of(meta):
    job = meta.get("job")
    if job is None and meta.get("job_text"):
        from hpc_mca.config import JobError, parse_job
        try:
            job = parse_job(meta["job_text"])
        except JobError:
            job = None
    return job


def scene_geometry(state, meta):
    """``(domain (x0, x1, y0, y1) m, periodic_x bool, interfaces [(x0, y0, x1, y1)])``.

    From ``meta["job"]`` (a :class:`hpc_mca.config.Job`) when given: the domain, its
    periodicity and the block boundaries inside it; otherwise ``meta["domain"]`` /
    ``meta["periodic_x"]`` if given, else the bounding box of the grid parts and automata
    centres, and the grid parts' boundaries inside it.
    """
    job = _job_of(meta)
    geoms = meta.get("geoms", [])
    if job is not None:
        domain = job.bounds
        periodic = bool(job.periodic_x)
        rects = [b.bounds for b in job.blocks]
    else:
        rects = [(g.x0, g.x0 + g.nxz * g.h, g.y0, g.y0 + g.ny * g.h) for g in geoms]
        periodic = bool(meta.get("periodic_x", any(g.periodic for g in geoms)))
        domain = meta.get("domain")
        if domain is None:
            xs = [r[0] for r in rects] + [r[1] for r in rects]
            if periodic and xs:             # the automata may lie beyond the seam
                xs = [min(xs), max(xs)]
            ys = [r[2] for r in rects] + [r[3] for r in rects]
            if "mca_a_x" in state and len(state["mca_a_x"]):
                if not (periodic and rects):
                    xs += [float(np.min(state["mca_a_x"])), float(np.max(state["mca_a_x"]))]
                ys += [float(np.min(state["mca_a_y"])), float(np.max(state["mca_a_y"]))]
            domain = (min(xs), max(xs), min(ys), max(ys)) if xs else (0.0, 0.0, 0.0, 0.0)
    x0, x1, y0, y1 = (float(v) for v in domain)
    tol = 1e-9 * max(x1 - x0, y1 - y0, 1e-300)
    segs = {}
    for bx0, bx1, by0, by1 in rects:
        for seg, on_side in (((bx0, by0, bx1, by0), abs(by0 - y0) < tol),
                             ((bx0, by1, bx1, by1), abs(by1 - y1) < tol),
                             ((bx0, by0, bx0, by1), abs(bx0 - x0) < tol),
                             ((bx1, by0, bx1, by1), abs(bx1 - x1) < tol)):
            if not on_side:                      # shared edges once
                segs.setdefault(tuple(round(v / tol) for v in seg), seg)
    return (x0, x1, y0, y1), periodic, [segs[k] for k in sorted(segs)]


def _grid_fields(state, p, g):
    """Node positions and fields of grid part p, seam closed; zone fields masked."""
    nodes = state[f"part{p}_nodes"]
    zones = state[f"part{p}_zones"]
    if g.periodic:                                   # close the periodic seam
        nodes = np.concatenate([nodes, nodes[:1]], axis=0)
    cols = np.arange(nodes.shape[0])
    rows = np.arange(nodes.shape[1])
    x = g.x0 + cols[:, None] * g.h + nodes[..., L.N_DX]
    y = g.y0 + rows[None, :] * g.h + nodes[..., L.N_DY]
    pr = zones[..., L.Z_P]
    si = stress_intensity(zones[..., L.Z_SXX] - pr, zones[..., L.Z_SYY] - pr,
                          zones[..., L.Z_SZZ] - pr, zones[..., L.Z_SXY])
    active = zones[..., L.Z_MAT] >= 0
    zone = {"stress_intensity": np.where(active, si, np.nan),
            "pressure": np.where(active, pr, np.nan),
            "eps_p": np.where(active, zones[..., L.Z_EPSP], np.nan)}
    return x, y, nodes, zone, active, zones[..., L.Z_MAT]


def _automata(state, domain, periodic):
    """Automaton arrays by gid (x wrapped into a periodic domain), or None."""
    if "mca_a_gid" not in state:
        return None
    a = {k[len("mca_a_"):]: np.asarray(v) for k, v in state.items() if k.startswith("mca_a_")}
    x = np.asarray(a["x"], dtype=float)
    if periodic and domain[1] > domain[0]:
        x = domain[0] + np.mod(x - domain[0], domain[1] - domain[0])
    a["x"] = x
    return a


def _write_netcdf(tmp, state, meta, domain, periodic, interfaces, auto, pairs):
    import netCDF4

    with netCDF4.Dataset(tmp, "w", format="NETCDF4") as ds:
        ds.Conventions = "CF-1.8"
        ds.format_version = FORMAT_VERSION
        ds.time = float(meta["time"])
        ds.step = int(meta["step"])
        ds.job_name = meta["job_name"]
        geoms = meta["geoms"]
        ds.grid_parts = len(geoms)
        ds.x_min, ds.x_max, ds.y_min, ds.y_max = domain
        ds.periodic_x = int(periodic)
        ds.interfaces = ";".join(",".join(repr(float(v)) for v in s) for s in interfaces)
        job = meta.get("job")
        text = getattr(job, "text", None) or meta.get("job_text")
        if text:
            ds.job_text = text
        for p, g in enumerate(geoms):
            x, y, nodes, zone, _, _ = _grid_fields(state, p, g)
            ds.createDimension(f"grid{p}_i", x.shape[0])
            ds.createDimension(f"grid{p}_j", x.shape[1])
            nz = zone["pressure"].shape
            ds.createDimension(f"grid{p}_k", nz[0])
            ds.createDimension(f"grid{p}_l", nz[1])
            for name, vals, units in (("x", x, "m"), ("y", y, "m"),
                                      ("vx", nodes[..., L.N_VX], "m s-1"),
                                      ("vy", nodes[..., L.N_VY], "m s-1")):
                v = ds.createVariable(f"grid{p}_{name}", "f8", (f"grid{p}_i", f"grid{p}_j"))
                v.units = units
                v[:] = vals
            for name, units in (("stress_intensity", "Pa"), ("pressure", "Pa"),
                                ("eps_p", "1")):
                v = ds.createVariable(f"grid{p}_{name}", "f8", (f"grid{p}_k", f"grid{p}_l"),
                                      fill_value=np.nan)
                v.units = units
                v[:] = zone[name]
        if auto is not None:
            ds.createDimension("automaton", len(auto["gid"]))
            cols = [("gid", "gid", "i8", "1"), ("x", "x", "f8", "m"), ("y", "y", "f8", "m"),
                    ("vx", "vx", "f8", "m s-1"), ("vy", "vy", "f8", "m s-1"),
                    ("d", "d", "f8", "m"), ("stress_intensity", "sint", "f8", "Pa"),
                    ("material", "mat", "i4", "1"), ("coupled", "coupled", "i1", "1")]
            for name, key, dtype, units in cols:
                if key not in auto:
                    continue
                v = ds.createVariable(f"mca_{name}", dtype, ("automaton",))
                v.units = units
                v[:] = auto[key]
            v = ds.createVariable("mca_pressure", "f8", ("automaton",))
            v.units = "Pa"
            v[:] = -auto["smean"]
            for name, key in (("contact_side", "contact_side"), ("anchor", "anchor")):
                if meta.get(key) is not None:
                    v = ds.createVariable(f"mca_{name}", "i1", ("automaton",))
                    v.units = "1"
                    v[:] = np.asarray(meta[key]).astype(np.int8)[auto["gid"]]
            if pairs is not None:
                ds.createDimension("pair", len(pairs[0]))
                for name, vals, dtype in (("pair_i", pairs[0], "i8"), ("pair_j", pairs[1], "i8"),
                                          ("pair_state", pairs[2], "i1")):
                    v = ds.createVariable(name, dtype, ("pair",))
                    v.units = "1"
                    v[:] = vals
                ds["pair_state"].long_name = "1 linked, 0 contact"


def _vtk_blocks(state, meta, domain, periodic, auto, pairs):
    from hpc_mca.io.vtkhdf import VTK_LINE, VTK_QUAD, VTK_VERTEX, Block

    blocks = []
    for p, g in enumerate(meta["geoms"]):
        x, y, nodes, zone, active, mat = _grid_fields(state, p, g)
        ni, nj = x.shape
        pts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
        k, l = np.nonzero(active)                       # zones that exist
        node = lambda i, j: i * nj + j                  # noqa: E731
        conn = np.column_stack([node(k, l), node(k + 1, l), node(k + 1, l + 1),
                                node(k, l + 1)]).ravel()  # counter-clockwise
        n_cells = k.size
        vel = np.zeros((x.size, 3))
        vel[:, 0] = nodes[..., L.N_VX].ravel()
        vel[:, 1] = nodes[..., L.N_VY].ravel()
        disp = np.zeros((x.size, 3))
        disp[:, 0] = nodes[..., L.N_DX].ravel()
        disp[:, 1] = nodes[..., L.N_DY].ravel()
        blocks.append(Block(
            f"grid{p}", pts, np.full(n_cells, VTK_QUAD, np.uint8), conn,
            np.arange(n_cells + 1, dtype=np.int64) * 4,
            point_data={"velocity": vel, "displacement": disp},
            cell_data={"stress_intensity": zone["stress_intensity"][k, l],
                       "pressure": zone["pressure"][k, l], "eps_p": zone["eps_p"][k, l],
                       "material": mat[k, l].astype(np.int32)}))
    if auto is not None and len(auto["gid"]):
        n = len(auto["gid"])
        pts = np.column_stack([auto["x"], auto["y"], np.zeros(n)])
        vel = np.column_stack([auto["vx"], auto["vy"], np.zeros(n)])
        pdata = {"velocity": vel, "diameter": np.asarray(auto["d"], dtype=float),
                 "stress_intensity": np.asarray(auto["sint"], dtype=float),
                 "pressure": -np.asarray(auto["smean"], dtype=float),
                 "gid": np.asarray(auto["gid"], dtype=np.int64)}
        for key in ("mat", "coupled"):
            if key in auto:
                pdata["material" if key == "mat" else key] = np.asarray(auto[key], np.int32)
        side = meta.get("contact_side")
        pdata["contact_side"] = (np.asarray(side, np.int32)[auto["gid"]] if side is not None
                                 else np.full(n, -1, np.int32))
        pdata["linked_to"] = _linked_to(auto, pairs, meta)
        blocks.append(Block("automata", pts, np.full(n, VTK_VERTEX, np.uint8),
                            np.arange(n, dtype=np.int64), np.arange(n + 1, dtype=np.int64),
                            point_data=pdata))
        if pairs is not None and len(pairs[0]):
            index = np.full(int(max(auto["gid"].max(), pairs[0].max(), pairs[1].max())) + 1,
                            -1, np.int64)
            index[auto["gid"]] = np.arange(n)
            i, j = index[pairs[0]], index[pairs[1]]
            keep = (i >= 0) & (j >= 0)
            if periodic:                                # no line across the whole domain
                keep &= np.abs(auto["x"][np.maximum(i, 0)] - auto["x"][np.maximum(j, 0)]) \
                    < 0.5 * (domain[1] - domain[0])
            m = int(keep.sum())
            blocks.append(Block("links", pts, np.full(m, VTK_LINE, np.uint8),
                                np.column_stack([i[keep], j[keep]]).ravel(),
                                np.arange(m + 1, dtype=np.int64) * 2,
                                cell_data={"state": np.asarray(pairs[2])[keep].astype(np.int8)}))
    return blocks


def _linked_to(auto, pairs, meta):
    """linked_body class of each automaton (-1 where it cannot be told: no pairs)."""
    n = len(auto["gid"])
    if pairs is None:
        return np.full(n, -1, np.int32)
    from hpc_mca.analysis.bodies import default_anchors, linked_body

    anchor = meta.get("anchor")
    anchor = (np.asarray(anchor, bool)[auto["gid"]] if anchor is not None else
              default_anchors(auto["y"], auto["d"], auto.get("coupled")))
    side = meta.get("contact_side")
    side = np.asarray(side)[auto["gid"]] if side is not None else None
    return linked_body(auto["gid"], pairs[0], pairs[1], pairs[2], anchor, side,
                       auto["y"]).astype(np.int32)


def write_snapshot(path, state, meta, paraview=True):
    """Write the gathered ``state`` (global index order, see ``gather_state`` of the
    engine) described by ``meta`` to ``path`` (netCDF) and, with ``paraview``, to the same
    name with the suffix ``.vtkhdf``.

    meta : {"time": s, "step": int, "job_name": str, "geoms": list of grid PartGeometry},
    and optionally "job" (the :class:`hpc_mca.config.Job`: domain, periodicity, block
    boundaries, job text), "contact_side" (int8 by gid: 1 above the contact surface at the
    start, 0 below, -1 outside the contact block), "anchor" (bool by gid). Without "job"
    the domain is the bounding box of what is there ("domain", "periodic_x" override).
    Raises :class:`hpc_mca.io.OutputError` if a file cannot be written (no file of this
    snapshot is left behind then).
    """
    domain, periodic, interfaces = scene_geometry(state, meta)
    auto = _automata(state, domain, periodic)
    pairs = None
    if auto is not None and "mca_p_gid_i" in state:
        st = np.asarray(state["mca_p_state"])
        keep = st >= 0
        pairs = (np.asarray(state["mca_p_gid_i"])[keep], np.asarray(state["mca_p_gid_j"])[keep],
                 st[keep])
    targets = [(path, lambda tmp: _write_netcdf(tmp, state, meta, domain, periodic,
                                                interfaces, auto, pairs))]
    if paraview:
        from hpc_mca.io.vtkhdf import write_vtkhdf

        vpath = os.path.splitext(path)[0] + ".vtkhdf"
        targets.append((vpath, lambda tmp: write_vtkhdf(
            tmp, _vtk_blocks(state, meta, domain, periodic, auto, pairs),
            {"time": float(meta["time"]), "step": int(meta["step"]),
             "job_name": str(meta["job_name"])})))
    try:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    except OSError as exc:
        raise output_error(exc, os.path.dirname(path), "create the snapshot directory") \
            from None
    done = []
    for target, write in targets:
        tmp = target + ".tmp"
        try:
            write(tmp)
            os.replace(tmp, target)
            done.append(target)
        except (OSError, RuntimeError) as exc:
            for leftover in [tmp] + done:           # no half snapshot: both files or none
                if os.path.exists(leftover):
                    os.remove(leftover)
            raise output_error(exc, target, "write the snapshot",
                               "earlier snapshots are unchanged") from None
