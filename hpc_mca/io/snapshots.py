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

Rank 0 writes; no rank holds the whole job: a :class:`SnapshotSource` brings rank 0 the
grid columns, automata and pairs one bounded range at a time (``CHUNK`` rows: gids, pairs by
their first gid, grid columns; :mod:`hpc_mca.parallel.ordered`), in the global order, and
rank 0 writes each range into its rows of the datasets; the other ranks take part in the
same collectives. The file is the same whatever the rank count. Both files are written
through temporary names and renamed; a failed write raises :class:`hpc_mca.io.OutputError`
(on every rank) and leaves the earlier snapshots as they were.
"""
import os

import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.probe import stress_intensity
from hpc_mca.io.errors import OutputError, output_error
from hpc_mca.parallel.ordered import KeyedRows

FORMAT_VERSION = 2
CHUNK = 1 << 18          # rows (automata, pairs, grid nodes) rank 0 holds at a time

__all__ = ["snapshot_path", "write_snapshot", "scene_geometry", "SnapshotSource",
           "FORMAT_VERSION", "CHUNK"]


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



# --------------------------------------------------------------------------------------------
# where the snapshot's content lies
# --------------------------------------------------------------------------------------------
AUTOMATON_KEYS = ("gid", "x", "y", "vx", "vy", "d", "sint", "smean", "mat", "coupled",
                  "contact_side", "anchor", "linked_to")


class SnapshotSource:
    """The rows of a snapshot as the ranks hold them (collective methods; rank 0 gets the
    rows, the others None).

    world : comm.World or SerialWorld; geoms : grid PartGeometry per part; grid : per part
    (node columns (n,) int, nodes (n, ny+1, NODE_NF), zone columns (m,) int (< nxz), zones
    (m, ny, ZONE_NF)), each column held by one rank; automata : {field: (n_a,)} of the
    automata this rank owns (keys of AUTOMATON_KEYS that exist, "gid" and "linked_to"
    required), or None without automata; pairs : {"gid_i", "gid_j", "state"} of the pairs
    this rank owns (state >= 0), or None. The automata's gids must be 0 .. N-1 when the rows
    lie on several ranks (the links' point indices are then the gids).
    """

    def __init__(self, world, geoms, grid, automata=None, pairs=None):
        self.world = world
        self.is_root = world.rank == 0
        self.geoms = geoms
        self.nodes = [KeyedRows(world, nc, {"v": nd}) for nc, nd, _, _ in grid]
        self.zones = [KeyedRows(world, zc, {"v": zn}) for _, _, zc, zn in grid]
        self.auto = self.pairs = None
        if automata is None:
            return
        cols = {k: np.asarray(automata[k]) for k in AUTOMATON_KEYS if k in automata}
        auto = KeyedRows(world, cols["gid"], cols)
        self.dense = auto.count == auto.key_end         # gids 0 .. N-1 (they are unique)
        if not self.dense:
            if world.size > 1:
                raise ValueError("snapshot: the automata's gids are not 0 .. N-1")
            order = np.argsort(cols["gid"], kind="stable")
            cols["row"] = np.empty(len(order), np.int64)
            cols["row"][order] = np.arange(len(order))
            auto = KeyedRows(world, cols["gid"], cols)
        self.auto = auto
        self.fields = [k for k in AUTOMATON_KEYS if k in cols]
        if pairs is not None:
            self.pairs = KeyedRows(world, pairs["gid_i"],
                                   {k: np.asarray(pairs[k]) for k in ("gid_i", "gid_j", "state")},
                                   order=np.asarray(pairs["gid_j"]))

    @classmethod
    def gathered(cls, state, geoms, meta):
        """The source of one process holding a gathered ``state`` (see write_snapshot)."""
        from hpc_mca.parallel.comm import SerialWorld

        grid = []
        for p, g in enumerate(geoms):
            nodes, zones = state[f"part{p}_nodes"], state[f"part{p}_zones"]
            grid.append((np.arange(len(nodes)), nodes, np.arange(len(zones)), zones))
        auto = pairs = None
        if "mca_a_gid" in state:
            auto = {k[len("mca_a_"):]: np.asarray(v) for k, v in state.items()
                    if k.startswith("mca_a_")}
            if "mca_p_gid_i" in state:
                st = np.asarray(state["mca_p_state"])
                keep = st >= 0
                pairs = {"gid_i": np.asarray(state["mca_p_gid_i"])[keep],
                         "gid_j": np.asarray(state["mca_p_gid_j"])[keep], "state": st[keep]}
            auto["linked_to"] = _linked_to(auto, pairs, meta)
        return cls(SerialWorld(), geoms, grid, auto, pairs)

    # -- ranges ----------------------------------------------------------------------------
    def node_columns(self, p, c0, c1):
        """Nodes of columns c0 .. c1-1 of part p (a periodic part's column n_node_cols is
        column 0 again: the closed seam), (c1-c0, ny+1, NODE_NF) on rank 0."""
        n = self.geoms[p].n_node_cols
        got = [self.nodes[p].take(c0, min(c1, n))] if c0 < n else []
        if c1 > n:
            got.append(self.nodes[p].take(0, c1 - n))
        if not self.is_root:
            return None
        return np.concatenate([v["v"] for v in got], axis=0)

    def zone_columns(self, p, c0, c1):
        got = self.zones[p].take(c0, c1)
        return got["v"] if self.is_root else None

    def automata(self, g0, g1):
        return self.auto.take(g0, g1, self.fields)

    def pair_rows(self, g0, g1):
        return self.pairs.take(g0, g1)

    def rows_of(self, gids):
        """Rows (points) of the automata with these gids, -1 for a gid not there (rank 0;
        collective)."""
        if self.dense:
            return np.asarray(gids, np.int64) if self.is_root else None
        return self.auto.lookup(gids, "row", fill=-1)

    def x_of(self, gids):
        return self.auto.lookup(gids, "x", fill=np.nan)

    def ranges(self, end):
        """(start, stop) key ranges of CHUNK keys covering 0 .. end-1."""
        return [(k, min(k + CHUNK, end)) for k in range(0, end, CHUNK)] if end > 0 else []


def _by_gid(values, a, key):
    """contact_side / anchor of the automata ``a`` (a dict of rows): ``values`` is True
    (the automata's own field ``key``) or an array by gid."""
    if values is True:
        return np.asarray(a[key])
    return np.asarray(values)[a["gid"]]


def _wrap(x, domain, periodic):
    x = np.asarray(x, dtype=float)
    if periodic and domain[1] > domain[0]:
        x = domain[0] + np.mod(x - domain[0], domain[1] - domain[0])
    return x


def _node_fields(g, cols, nodes):
    """Present node positions x, y (len(cols), ny+1), m, of the node columns ``cols``."""
    rows = np.arange(nodes.shape[1])
    x = g.x0 + cols[:, None] * g.h + nodes[..., L.N_DX]
    y = g.y0 + rows[None, :] * g.h + nodes[..., L.N_DY]
    return x, y


def _zone_fields(zones):
    """Zone fields (NaN where there is no zone), whether a zone is there, its material."""
    pr = zones[..., L.Z_P]
    si = stress_intensity(zones[..., L.Z_SXX] - pr, zones[..., L.Z_SYY] - pr,
                          zones[..., L.Z_SZZ] - pr, zones[..., L.Z_SXY])
    active = zones[..., L.Z_MAT] >= 0
    zone = {"stress_intensity": np.where(active, si, np.nan),
            "pressure": np.where(active, pr, np.nan),
            "eps_p": np.where(active, zones[..., L.Z_EPSP], np.nan)}
    return zone, active, zones[..., L.Z_MAT]


def _column_ranges(n, ny):
    """(c0, c1) column ranges of about CHUNK nodes each, covering 0 .. n-1."""
    step = max(CHUNK // max(ny + 1, 1), 1)
    return [(c, min(c + step, n)) for c in range(0, n, step)]


def _node_count(g):
    return g.n_node_cols + (1 if g.periodic else 0)     # a periodic part closes its seam


# --------------------------------------------------------------------------------------------
# netCDF: operations, applied by rank 0
# --------------------------------------------------------------------------------------------
def _netcdf_ops(src, meta, domain, periodic, interfaces):
    """The file as a sequence of operations (("attr", name, value), ("dim", name, size),
    ("var", name, dtype, dims, units, fill), ("put", name, start, values)); the source's
    collectives run as the sequence is walked, on every rank alike (values: None off rank
    0)."""
    yield ("attr", "Conventions", "CF-1.8")
    yield ("attr", "format_version", FORMAT_VERSION)
    yield ("attr", "time", float(meta["time"]))
    yield ("attr", "step", int(meta["step"]))
    yield ("attr", "job_name", meta["job_name"])
    geoms = meta["geoms"]
    yield ("attr", "grid_parts", len(geoms))
    for name, v in zip(("x_min", "x_max", "y_min", "y_max"), domain):
        yield ("attr", name, v)
    yield ("attr", "periodic_x", int(periodic))
    yield ("attr", "interfaces",
           ";".join(",".join(repr(float(v)) for v in s) for s in interfaces))
    job = meta.get("job")
    text = getattr(job, "text", None) or meta.get("job_text")
    if text:
        yield ("attr", "job_text", text)
    for p, g in enumerate(geoms):
        ni, nj = _node_count(g), g.ny + 1
        yield ("dim", f"grid{p}_i", ni)
        yield ("dim", f"grid{p}_j", nj)
        yield ("dim", f"grid{p}_k", g.nxz)
        yield ("dim", f"grid{p}_l", g.ny)
        node_vars = (("x", "m"), ("y", "m"), ("vx", "m s-1"), ("vy", "m s-1"))
        zone_vars = (("stress_intensity", "Pa"), ("pressure", "Pa"), ("eps_p", "1"))
        for name, units in node_vars:
            yield ("var", f"grid{p}_{name}", "f8", (f"grid{p}_i", f"grid{p}_j"), units, None)
        for name, units in zone_vars:
            yield ("var", f"grid{p}_{name}", "f8", (f"grid{p}_k", f"grid{p}_l"), units,
                   np.nan)
        for c0, c1 in _column_ranges(ni, g.ny):
            nodes = src.node_columns(p, c0, c1)
            if nodes is None:
                continue
            x, y = _node_fields(g, np.arange(c0, c1), nodes)
            for name, vals in (("x", x), ("y", y), ("vx", nodes[..., L.N_VX]),
                               ("vy", nodes[..., L.N_VY])):
                yield ("put", f"grid{p}_{name}", c0, vals)
        for c0, c1 in _column_ranges(g.nxz, g.ny):
            zones = src.zone_columns(p, c0, c1)
            if zones is None:
                continue
            zone, _, _ = _zone_fields(zones)
            for name, _ in zone_vars:
                yield ("put", f"grid{p}_{name}", c0, zone[name])
    if src.auto is None:
        return
    yield ("dim", "automaton", src.auto.count)
    cols = [("gid", "gid", "i8", "1"), ("x", "x", "f8", "m"), ("y", "y", "f8", "m"),
            ("vx", "vx", "f8", "m s-1"), ("vy", "vy", "f8", "m s-1"),
            ("d", "d", "f8", "m"), ("stress_intensity", "sint", "f8", "Pa"),
            ("material", "mat", "i4", "1"), ("coupled", "coupled", "i1", "1")]
    cols = [c for c in cols if c[1] in src.fields]
    for name, _, dtype, units in cols:
        yield ("var", f"mca_{name}", dtype, ("automaton",), units, None)
    yield ("var", "mca_pressure", "f8", ("automaton",), "Pa", None)
    extra = [k for k in ("contact_side", "anchor") if meta.get(k) is not None]
    for key in extra:
        yield ("var", f"mca_{key}", "i1", ("automaton",), "1", None)
    row = 0
    for g0, g1 in src.ranges(src.auto.key_end):
        a = src.automata(g0, g1)
        if a is None:
            continue
        a["x"] = _wrap(a["x"], domain, periodic)
        for name, key, _, _ in cols:
            yield ("put", f"mca_{name}", row, a[key])
        yield ("put", "mca_pressure", row, -a["smean"])
        for key in extra:
            yield ("put", f"mca_{key}", row,
                   _by_gid(meta[key], a, key).astype(np.int8))
        row += len(a["gid"])
    if src.pairs is None:
        return
    yield ("dim", "pair", src.pairs.count)
    for name, dtype in (("pair_i", "i8"), ("pair_j", "i8"), ("pair_state", "i1")):
        yield ("var", name, dtype, ("pair",), "1", None)
    yield ("long_name", "pair_state", "1 linked, 0 contact")
    row = 0
    for g0, g1 in src.ranges(src.pairs.key_end):
        pr = src.pair_rows(g0, g1)
        if pr is None:
            continue
        for name, key in (("pair_i", "gid_i"), ("pair_j", "gid_j"), ("pair_state", "state")):
            yield ("put", name, row, pr[key])
        row += len(pr["gid_i"])


def _write_netcdf(tmp, ops):
    import netCDF4

    with netCDF4.Dataset(tmp, "w", format="NETCDF4") as ds:
        for op in ops:
            kind = op[0]
            if kind == "attr":
                ds.setncattr(op[1], op[2])
            elif kind == "dim":
                ds.createDimension(op[1], op[2])
            elif kind == "var":
                _, name, dtype, dims, units, fill = op
                v = ds.createVariable(name, dtype, dims, fill_value=fill) if fill is not None \
                    else ds.createVariable(name, dtype, dims)
                v.units = units
            elif kind == "long_name":
                ds[op[1]].long_name = op[2]
            elif len(op[3]):                               # put
                ds[op[1]][op[2]:op[2] + len(op[3])] = op[3]


# --------------------------------------------------------------------------------------------
# VTKHDF: blocks as pieces
# --------------------------------------------------------------------------------------------
def _grid_pieces(src, p, g):
    """Pieces of the block of grid part p: node columns (points, velocity, displacement),
    then zone columns (quads of the zones that exist, their fields)."""
    from hpc_mca.io.vtkhdf import VTK_QUAD

    nj = g.ny + 1
    for c0, c1 in _column_ranges(_node_count(g), g.ny):
        nodes = src.node_columns(p, c0, c1)
        if nodes is None:
            yield None
            continue
        x, y = _node_fields(g, np.arange(c0, c1), nodes)
        m = x.size
        vel = np.zeros((m, 3))
        vel[:, 0] = nodes[..., L.N_VX].ravel()
        vel[:, 1] = nodes[..., L.N_VY].ravel()
        disp = np.zeros((m, 3))
        disp[:, 0] = nodes[..., L.N_DX].ravel()
        disp[:, 1] = nodes[..., L.N_DY].ravel()
        yield {"points": np.column_stack([x.ravel(), y.ravel(), np.zeros(m)]),
               "point_data": {"velocity": vel, "displacement": disp}}
    for c0, c1 in _column_ranges(g.nxz, g.ny):
        zones = src.zone_columns(p, c0, c1)
        if zones is None:
            yield None
            continue
        zone, active, mat = _zone_fields(zones)
        k, l = np.nonzero(active)                       # zones that exist
        kk = k + c0
        node = lambda i, j: i * nj + j                  # noqa: E731
        conn = np.column_stack([node(kk, l), node(kk + 1, l), node(kk + 1, l + 1),
                                node(kk, l + 1)]).ravel()  # counter-clockwise
        yield {"cells": (np.full(k.size, VTK_QUAD, np.uint8), conn, np.full(k.size, 4)),
               "cell_data": {"stress_intensity": zone["stress_intensity"][k, l],
                             "pressure": zone["pressure"][k, l], "eps_p": zone["eps_p"][k, l],
                             "material": mat[k, l].astype(np.int32)}}


def _automata_points(src, domain, periodic):
    """(gid range, automata of it with x wrapped, points) for each range (None off rank 0)."""
    for g0, g1 in src.ranges(src.auto.key_end):
        a = src.automata(g0, g1)
        if a is None:
            yield None
            continue
        a["x"] = _wrap(a["x"], domain, periodic)
        n = len(a["gid"])
        yield a, np.column_stack([a["x"], a["y"], np.zeros(n)])


def _automata_pieces(src, meta, domain, periodic):
    from hpc_mca.io.vtkhdf import VTK_VERTEX

    side = meta.get("contact_side")
    row = 0
    for got in _automata_points(src, domain, periodic):
        if got is None:
            yield None
            continue
        a, pts = got
        n = len(a["gid"])
        pdata = {"velocity": np.column_stack([a["vx"], a["vy"], np.zeros(n)]),
                 "diameter": np.asarray(a["d"], dtype=float),
                 "stress_intensity": np.asarray(a["sint"], dtype=float),
                 "pressure": -np.asarray(a["smean"], dtype=float),
                 "gid": np.asarray(a["gid"], dtype=np.int64)}
        for key in ("mat", "coupled"):
            if key in a:
                pdata["material" if key == "mat" else key] = np.asarray(a[key], np.int32)
        pdata["contact_side"] = (_by_gid(side, a, "contact_side").astype(np.int32)
                                 if side is not None else np.full(n, -1, np.int32))
        pdata["linked_to"] = np.asarray(a["linked_to"], np.int32)
        yield {"points": pts, "cells": (np.full(n, VTK_VERTEX, np.uint8),
                                        row + np.arange(n, dtype=np.int64), np.ones(n)),
               "point_data": pdata}
        row += n


def _links_pieces(src, domain, periodic):
    """Lines between linked and contact pairs' centres (points: the automata again); pairs
    across the periodic seam are left out."""
    from hpc_mca.io.vtkhdf import VTK_LINE

    for got in _automata_points(src, domain, periodic):
        yield None if got is None else {"points": got[1]}
    for g0, g1 in src.ranges(src.pairs.key_end):
        pr = src.pair_rows(g0, g1)
        ask = None if pr is None else np.concatenate([pr["gid_i"], pr["gid_j"]])
        rows = src.rows_of(ask)
        xs = src.x_of(ask) if periodic else None
        if pr is None:
            yield None
            continue
        m = len(pr["gid_i"])
        i, j = rows[:m], rows[m:]
        keep = (i >= 0) & (j >= 0)
        if periodic:                                    # no line across the whole domain
            x = _wrap(xs, domain, periodic)
            keep &= np.abs(x[:m] - x[m:]) < 0.5 * (domain[1] - domain[0])
        k = int(keep.sum())
        yield {"cells": (np.full(k, VTK_LINE, np.uint8),
                         np.column_stack([i[keep], j[keep]]).ravel(), np.full(k, 2)),
               "cell_data": {"state": np.asarray(pr["state"])[keep].astype(np.int8)}}


def _vtk_blocks(src, meta, domain, periodic):
    from hpc_mca.io.vtkhdf import StreamBlock

    blocks = [StreamBlock(f"grid{p}", _grid_pieces(src, p, g),
                          (_node_count(g) * (g.ny + 1), g.nxz * g.ny, 4 * g.nxz * g.ny))
              for p, g in enumerate(meta["geoms"])]
    if src.auto is not None and src.auto.count:
        n = src.auto.count
        blocks.append(StreamBlock("automata", _automata_pieces(src, meta, domain, periodic),
                                  (n, n, n)))
        if src.pairs is not None and src.pairs.count:
            m = src.pairs.count
            blocks.append(StreamBlock("links", _links_pieces(src, domain, periodic),
                                      (n, m, 2 * m)))
    return blocks


def _linked_to(auto, pairs, meta):
    """linked_body class of each automaton of a gathered state (-1 where it cannot be told:
    no pairs)."""
    n = len(auto["gid"])
    if pairs is None:
        return np.full(n, -1, np.int32)
    from hpc_mca.analysis.bodies import default_anchors, linked_body

    anchor = meta.get("anchor")
    anchor = (_by_gid(anchor, auto, "anchor").astype(bool) if anchor is not None
              else default_anchors(auto["y"], auto["d"], auto.get("coupled")))
    side = meta.get("contact_side")
    side = _by_gid(side, auto, "contact_side") if side is not None else None
    return linked_body(auto["gid"], pairs["gid_i"], pairs["gid_j"], pairs["state"], anchor,
                       side, auto["y"]).astype(np.int32)


def write_snapshot(path, state, meta, paraview=True):
    """Write a snapshot to ``path`` (netCDF) and, with ``paraview``, to the same name with
    the suffix ``.vtkhdf``.

    state : a :class:`SnapshotSource` (the engine's: collective, call on every rank), or
    the gathered state of one process (global index order, see ``gather_state`` of the
    engine: ``part<p>_nodes``, ``part<p>_zones``, ``mca_a_*`` by gid, ``mca_p_*``).
    meta : {"time": s, "step": int, "job_name": str, "geoms": list of grid PartGeometry},
    and optionally "job" (the :class:`hpc_mca.config.Job`: domain, periodicity, block
    boundaries, job text), "contact_side" (an int8 array by gid: 1 above the contact
    surface at the start, 0 below, -1 outside the contact block; or True: the automata's
    own ``contact_side`` field), "anchor" (a bool array by gid, or True: the automata's
    ``anchor`` field). Without "job" the domain is the bounding box of what is there
    ("domain", "periodic_x" override).
    Raises :class:`hpc_mca.io.OutputError` if a file cannot be written (no file of this
    snapshot is left behind then).
    """
    src = state if isinstance(state, SnapshotSource) else \
        SnapshotSource.gathered(state, meta["geoms"], meta)
    domain, periodic, interfaces = scene_geometry({} if state is src else state, meta)
    targets = [(path, lambda: _netcdf_ops(src, meta, domain, periodic, interfaces),
                _write_netcdf)]
    if paraview:
        from hpc_mca.io import vtkhdf

        attrs = {"time": float(meta["time"]), "step": int(meta["step"]),
                 "job_name": str(meta["job_name"])}
        targets.append((os.path.splitext(path)[0] + ".vtkhdf",
                        lambda: _vtk_blocks(src, meta, domain, periodic),
                        lambda tmp, blocks: vtkhdf.write_vtkhdf(tmp, blocks, attrs)))
    failure = None
    if src.is_root:
        try:
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        except OSError as exc:
            failure = output_error(exc, os.path.dirname(path),
                                   "create the snapshot directory")
    done = []
    for target, pieces, write in targets:
        parts = pieces()
        if not src.is_root or failure is not None:
            _drain(parts)                           # the collectives, in step with rank 0
            continue
        tmp = target + ".tmp"
        try:
            write(tmp, parts)
            os.replace(tmp, target)
            done.append(target)
        except (OSError, RuntimeError) as exc:
            for leftover in [tmp] + done:           # no half snapshot: both files or none
                if os.path.exists(leftover):
                    os.remove(leftover)
            failure = output_error(exc, target, "write the snapshot",
                                   "earlier snapshots are unchanged")
            _drain(parts)
    if src.world.size > 1:                          # every rank raises it
        info = None if failure is None else (failure.errno, failure.strerror,
                                              failure.filename, failure.what, failure.note)
        info = src.world.bcast(info)
        failure = None if info is None else OutputError(*info)
    if failure is not None:
        raise failure from None


def _drain(parts):
    """Walk what a writer left of ``parts`` (an operation generator or a list of
    StreamBlocks), so that every collective in it runs."""
    for item in parts:
        for _ in (item.pieces if hasattr(item, "pieces") else ()):
            pass
