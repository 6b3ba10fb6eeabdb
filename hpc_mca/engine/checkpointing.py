"""Simulation state <-> checkpoint datasets, and the job-compatibility check on restart.

Every dataset is in global index order (grid columns), so a checkpoint does not depend on
the decomposition: a run written on 3 ranks restarts on 1 or 2 with the same result.

Datasets (format version 1), per grid part p:

* ``grid/p<p>/nodes``  (n_node_cols, ny+1, NODE_NF) — displacement, velocity, mass;
* ``grid/p<p>/zones``  (nxz, ny, ZONE_NF) — stresses, area, energy, corner forces, ...;
* ``grid/p<p>/centre`` (n_node_cols,) — present column centre x, m (decides ownership).

File attributes: step, time, dt_prev, dt_stable, energy bookkeeping, sensor records
written, job file text, code version, nprocs, format version.
"""
import numpy as np

from hpc_mca import __version__
from hpc_mca.config.compat import RestartError, check_compatible, flatten, job_differences  # noqa: F401 (moved to config.compat)
from hpc_mca.grid import layout as L

FORMAT_VERSION = 1


def grid_datasets(solver):
    """Dict name -> Distributed of this rank's owned grid columns."""
    from hpc_mca.io.checkpoint import Distributed

    out = {}
    for p, part in enumerate(solver.parts):
        g = part.geom
        n = part.n_owned
        rows = (part.start + np.arange(n)) % g.n_node_cols
        nodes = part.nodes[1:n + 1]
        zones = part.zones[1:n + 1]
        exists = rows < g.nxz
        centre = g.node_x(part.start + np.arange(n)) + \
            nodes[:, :, L.N_DX].mean(axis=1)
        out[f"grid/p{p}/nodes"] = Distributed((g.n_node_cols,) + nodes.shape[1:],
                                              rows.astype(np.int64), np.ascontiguousarray(nodes))
        out[f"grid/p{p}/zones"] = Distributed((g.nxz,) + zones.shape[1:],
                                              rows[exists].astype(np.int64),
                                              np.ascontiguousarray(zones[exists]))
        out[f"grid/p{p}/centre"] = Distributed((g.n_node_cols,), rows.astype(np.int64),
                                               np.ascontiguousarray(centre))
    return out


def state_attrs(sim, n_records):
    """File attributes that describe the run state (identical on all ranks)."""
    ke, ie, w = sim.energy
    return {
        "state_format_version": FORMAT_VERSION,
        "code_version": __version__,
        "step": int(sim.step),
        "time": float(sim.t),
        "dt_prev": float(sim.dt_prev if sim.dt_prev is not None else -1.0),
        "dt_stable": float(sim.dt_stable),
        "e0": float(sim.e0 if sim.e0 is not None else np.nan),
        "e_max": float(sim.e_max),
        "w_max": float(sim.w_max),
        "work_total": float(sim.world.sum_array([sim.work])[0]),
        **sim.link_counts(),
        "sensor_records": int(n_records),
        "nprocs": int(sim.world.size),
        "job_name": sim.job.name,
        "job_text": sim.job.text,
        "next_time_checkpoint": float(sim.next_time_checkpoint),
    }


def restore_grid(solver, path, world, read):
    """Rebuild this rank's grid parts from a checkpoint.

    ``read(select)`` reads datasets (collective) with the given row selections. Ownership
    is recomputed from the checkpointed column centres, so any rank count works; ghost
    columns are read directly (they equal the owners' copies bit for bit).
    """
    from hpc_mca.grid.part import GridPart
    from hpc_mca.parallel.decomposition import column_ranges, owner_of

    names = {f"grid/p{p}/centre": None for p in range(len(solver.geoms))}
    _, centres = read(names)
    ranges_all = []
    select = {}
    masks = {}
    for p, g in enumerate(solver.geoms):
        centre = centres[f"grid/p{p}/centre"]
        owners = owner_of(centre, solver.strip, g.length_x if g.periodic else None)
        ranges = column_ranges(owners, world.size, g.periodic)
        ranges_all.append(ranges)
        start, stop = ranges[world.rank]
        cols = np.arange(start - 1, stop + 1)
        exists = np.array([g.column_exists(c) for c in cols], dtype=bool)
        node_rows = np.array([g.wrap(c) for c in cols[exists]], dtype=np.int64)
        zcols = cols[:-1]
        zexists = np.array([g.zone_exists(c) for c in zcols], dtype=bool)
        zone_rows = np.array([g.wrap(c) % max(g.nxz, 1) for c in zcols[zexists]],
                             dtype=np.int64)
        select[f"grid/p{p}/nodes"] = node_rows
        select[f"grid/p{p}/zones"] = zone_rows
        masks[p] = (exists, zexists)
    _, data = read(select)
    parts = []
    for p, g in enumerate(solver.geoms):
        start, stop = ranges_all[p][world.rank]
        part = GridPart(g, start, stop, solver.mats)
        exists, zexists = masks[p]
        part.nodes[exists] = data[f"grid/p{p}/nodes"]
        part.zones[zexists] = data[f"grid/p{p}/zones"]
        parts.append(part)
    solver.parts = parts
    solver.ranges = ranges_all
    solver._rebuild_boundaries()


def mca_datasets(mca, world):
    """Dict name -> Distributed of the automata (rows = gid) and the pairs this rank owns.

    Pairs are stored in global (gid_i, gid_j) order: the row of a pair is the number of
    pairs of all smaller gid_i (an all-reduce of per-automaton pair counts) plus its rank
    among the pairs of its gid_i, so the file does not depend on the decomposition.
    """
    from hpc_mca.io.checkpoint import Distributed
    from hpc_mca.mca.distributed import STATE_A, STATE_P

    a, p = mca.owned_state()
    n_total = int(world.sum_array([len(a["gid"])])[0])
    out = {}
    rows = a["gid"].astype(np.int64)
    for k in STATE_A:
        if k in ("xb", "yb"):
            continue
        out[f"mca/automata/{k}"] = Distributed((n_total,), rows, np.ascontiguousarray(a[k]))
    counts = np.zeros(n_total)
    np.add.at(counts, p["gid_i"], 1.0)
    counts = world.sum_array(counts).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(counts)[:-1]])
    order = np.lexsort((p["gid_j"], p["gid_i"]))
    gi = p["gid_i"][order]
    first = np.searchsorted(gi, gi, side="left")          # start of each gid_i group
    prow = offset[gi] + (np.arange(len(gi)) - first)
    n_pairs = int(counts.sum())
    for k in STATE_P:
        out[f"mca/pairs/{k}"] = Distributed((n_pairs,), prow.astype(np.int64),
                                            np.ascontiguousarray(p[k][order]))
    return out


def restore_mca(mca, world, read):
    """Replace the automata of ``mca`` (a DistributedMCA) by the checkpointed ones."""
    from hpc_mca.mca.distributed import STATE_A, STATE_P

    _, xs = read({"mca/automata/x": None})
    x = xs["mca/automata/x"]
    mine = np.flatnonzero(mca._owner(x, np.arange(len(x))) == world.rank).astype(np.int64)
    names = [k for k in STATE_A if k not in ("xb", "yb")]
    _, av = read({f"mca/automata/{k}": mine for k in names})
    owned = {k: av[f"mca/automata/{k}"] for k in names}
    owned["xb"] = owned["x"].copy()
    owned["yb"] = owned["y"].copy()
    _, keys = read({"mca/pairs/gid_i": None, "mca/pairs/gid_j": None})
    gi, gj = keys["mca/pairs/gid_i"], keys["mca/pairs/gid_j"]
    gids = owned["gid"]
    rows = np.flatnonzero(np.isin(gi, gids) | np.isin(gj, gids)).astype(np.int64)
    _, pv = read({f"mca/pairs/{k}": rows for k in STATE_P})
    pairs = {k: pv[f"mca/pairs/{k}"] for k in STATE_P}
    mca._rebuild_local(owned, pairs)
