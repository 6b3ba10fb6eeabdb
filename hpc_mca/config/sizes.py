"""How big a job is, and whether it fits, from the validated :class:`Job` alone.

Nothing job-sized is allocated here: zones, nodes, automata and pairs are counted from the
blocks' geometry with the same formulas the builders use (``scenes.build.grid_parts``,
``mca.packing.block``, ``coupling.lattice.node_centred_packing``), and the memory of each
rank is estimated from the bytes per item of the field registries. :func:`check_fits`
turns that into a one-line :class:`JobError` before anything is built.

Counts (per block; ``d`` = cell, ``h = sqrt(3)/2 d``):

* grid block: ``nx * ny`` zones; nodes per grid *part* (a rectangle of touching grid
  blocks): ``(nxz + 1) (ny + 1)``, ``nxz (ny + 1)`` when periodic along x;
* mca block touching a grid block (node-centred lattice): square ``(nx + 1) (ny + 1)``
  automata (``nx (ny + 1)`` periodic), the lattice neighbours linked; hex_x rows laid from
  the coupled face, ``floor(Ly/h) + 1`` of them, of nx + 1 and nx automata (nx and nx
  periodic); hex_y the same with columns;
* free mca block: ``square`` nx x ny; ``hex_x`` rows of nx and nx - 1 (every other row is
  shifted by d/2 and loses its last automaton unless periodic), ``ny' = floor((Ly - d)/h)
  + 1`` rows; ``hex_y`` the same with columns;
* pairs: the linked lattice neighbours (2 per automaton in a square lattice, 3 in a
  hexagonal one, fewer at the edges), plus the neighbour-list candidates of the local
  systems when contacts are on (lattice shells within (1 + skin) d).

Memory per rank (bytes), the largest over the ranks:

``FIXED_PROCESS_BYTES`` (interpreter, numpy, numba kernels, MPI, HDF5; measured; less
without automata) + the rank's strip of the state (zones, nodes, automata, pairs with their
adjacency, ghost layers) + the larger of two transients: the set-up, when the rank builds
the automata of its strip and a margin around it (``scenes.strip_automata``, with the
packings' arrays and the pair construction's temporaries) and then takes that selection
apart field by field into its local system (``mca.distributed``: at most one field held
twice), whose first neighbour search follows (candidate buffers); and a checkpoint write
(the owned pairs copied once into global order, chunked prefix sums of the pair rows, the
writer's sort of each shared rows array; the grid in blocks of at most CHUNK_BYTES, gathered
on rank 0). Strips are cut as the engine
cuts them, at equal estimated cost along x (each block's items spread evenly over its
width). Checked against tools/bench_scale.py (1e6 zones + 1e6 automata, runs without a
checkpoint) on 1 to 8 ranks: see docs/performance.md.

Sizes that no memory can hold are refused in any case, ``force`` or not: any count above
2**53 (counts are summed over ranks in float64, exact only up to 2**53) and a run of more
than 2**52 steps (time t then grows by less than its rounding: t + dt == t).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import JobError
from .fields import fmt_num

__all__ = ["BlockSize", "PartSize", "JobSizes", "MemoryEstimate", "count", "estimate_memory",
           "available_memory", "check_fits", "format_bytes", "describe_memory", "MAX_COUNT",
           "MAX_STEPS", "FIXED_GRID_ONLY_BYTES",
           "FIXED_PROCESS_BYTES", "FORCE_HINT"]

MAX_COUNT = 2**53
"""Largest count of anything (zones, automata, pairs, cells) that is accepted."""
MAX_STEPS = 2**52
"""Largest number of time steps that is accepted (t + dt must still differ from t)."""
FIXED_PROCESS_BYTES = 282 * 2**20
"""Memory of one process before any state: Python, numpy, scipy, numba and its compiled
kernels, mpi4py, h5py, netCDF4. The default job (1200 zones, 280 automata, < 1 MiB of
state) peaks at 282 MiB resident on one rank (a ~100-item job of tools/bench_scale.py,
fewer kernels loaded, at 212 MiB)."""
FIXED_GRID_ONLY_BYTES = 216 * 2**20
"""The same for a job without automata (the automata's kernels are never loaded):
jobs/lamb_grid.toml (60 000 zones, 15 MiB of state) peaks at 216 MiB."""
FORCE_HINT = "pass --force to try anyway"
"""How a message says that the memory estimate can be overridden (the CLI's option)."""

SQ3 = math.sqrt(3.0)
CHUNK_BYTES = 64 * 2**20           # hpc_mca.io.checkpoint.CHUNK_BYTES (not imported: h5py)


def _registry_bytes(registry) -> int:
    return int(sum(np.dtype(v[0]).itemsize for v in registry.values()))


def _item_bytes():
    """Bytes per item of the state, from the field registries (imported lazily: the
    registries' packages load numba)."""
    from hpc_mca.grid import layout as L
    from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS

    adjacency = 2 * (8 + 1 + 8)        # per pair, both sides: col_pair, col_side, _col_gid
    return {
        # GridPart: nodes + bc_flag (2 int8); its fext, bc_val, fcpl, fcpl_ext (2 float64
        # each) are zeros that stay untouched (never resident) except on the few boundary
        # and interface nodes (measured: 4e6 zones, 215 B per zone and node all told)
        "node": 8 * L.NODE_NF + 2,
        "zone": 8 * L.ZONE_NW,          # state fields + the stable-step scratch
        # every registry field + row_ptr
        "automaton": _registry_bytes(AUTOMATON_FIELDS) + 8,
        "pair": _registry_bytes(PAIR_FIELDS) + adjacency,
        # a neighbour search (set-up and every rebuild; transient): the candidate buffers
        # (2 int64 arrays of 8 n), and per pair the keys compared and np.isin's sort
        "search_automaton": 2 * 8 * 8,
        "search_pair": 6 * 8,
        # set-up: the strip's selection (scenes.strip_automata.Selection) as resident
        # memory. Its system's fields are zero-filled (calloc: pages stay unmapped until
        # written) and only those the builder writes are resident: per automaton gid, x,
        # y, vol, d, sref, mat, inertia, mass, xb, yb and row_ptr, with the packings'
        # arrays (x, y, vol, sref, d, jfac, mat) and the lattice indices (k, m); per pair
        # i, j, gid_i, gid_j, state, q0 and q (2 each), S, w (2), strength, r_prev, the
        # adjacency, and the lattice search's (i, j), their ordered copies and the
        # reference-state temporaries of MCASystem._new_pairs (tools/profile_setup.py:
        # 56 MiB of temporaries for 2e5 automata and 4e5 pairs)
        "setup_automaton": 12 * 8 + 9 * 8,
        "setup_pair": 13 * 8 + 1 + adjacency + 13 * 8,
        # scenes.build.grid_parts joins block rectangles (no map of the domain's cells), and a
        # part's materials are looked up per strip from its rectangles
        "domain_cell": 0,
        "part_zone": 0,
        # parallel.prefix.exclusive_offsets: three float64 arrays of one chunk of gids
        "checkpoint_automaton_chunk": 3 * 8,
        "state_automaton": _registry_bytes({k: v for k, v in AUTOMATON_FIELDS.items()
                                            if v[2] == "state"}),
        "state_pair": _registry_bytes({k: v for k, v in PAIR_FIELDS.items()
                                       if v[2] == "state"}),
    }


# ---------------------------------------------------------------------------------------
# counts
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BlockSize:
    """Items of one block. ``nodes`` are its share of its grid part's nodes (by zones);
    ``pairs`` the linked lattice pairs, ``candidates`` the estimated neighbour-list pairs
    (contacts on); ``lattice``: "grid", "node-centred" or the packing."""

    index: int
    name: str
    kind: str
    lattice: str
    x0: float
    x1: float
    zones: int = 0
    nodes: int = 0
    automata: int = 0
    pairs: int = 0
    candidates: int = 0


@dataclass(frozen=True)
class PartSize:
    """A grid part: the bounding rectangle of touching grid blocks (``blocks``: indices)."""

    blocks: tuple
    x0: float
    x1: float
    nxz: int
    ny: int
    periodic: bool

    @property
    def nodes(self) -> int:
        return (self.nxz if self.periodic else self.nxz + 1) * (self.ny + 1)

    @property
    def zones(self) -> int:
        return self.nxz * self.ny


@dataclass(frozen=True)
class JobSizes:
    """Everything counted: per block and per part, the domain's grid cells (the material
    map of ``grid_parts``), the steps (exact for ``time.steps``, else a lower bound from
    the largest step the Courant limits allow) and that step's upper bound ``dt_max``, s."""

    blocks: tuple
    parts: tuple
    domain_cells: int
    steps: int
    dt_max: float

    @property
    def zones(self) -> int:
        return sum(b.zones for b in self.blocks)

    @property
    def nodes(self) -> int:
        return sum(p.nodes for p in self.parts)

    @property
    def automata(self) -> int:
        return sum(b.automata for b in self.blocks)

    @property
    def pairs(self) -> int:
        return sum(b.pairs for b in self.blocks)


def _big(n) -> str:
    """A count in a message, 3 digits; also for integers beyond the float range."""
    if n < 1e300:
        return f"{float(n):.3g}"
    return f"~1e+{int(math.log10(n))}"


def _lattice_count(length, spacing, periodic, first):
    """mca.packing.block's count of lattice sites along one direction."""
    if periodic:
        return int(round(length / spacing))
    return int(math.floor((length - first) / spacing + 1e-9)) + 1


def _row_links(m, periodic):
    """Links along a row of m lattice sites (a periodic row closes on itself)."""
    if m <= 1:
        return 0
    if periodic:
        return m if m > 2 else 1
    return m - 1


def _shell_candidates(kind, skin):
    """Neighbour-list candidates per automaton in a perfect lattice: half the sites in the
    shells beyond the first with distance < (1 + skin) d (shells: square sqrt2 d, 2 d;
    hexagonal sqrt3 d, 2 d; 4 resp. 6 sites each)."""
    shells = (SQ3, 2.0) if kind in ("hex_x", "hex_y") else (math.sqrt(2.0), 2.0)
    sites = 6 if kind in ("hex_x", "hex_y") else 4
    return sum(sites for r in shells if 1.0 + skin >= r) / 2.0


def _mca_counts(b, periodic, node_centred, substeps=1):
    """(automata, linked pairs, lattice name) of one mca block."""
    from hpc_mca.coupling.lattice import line_offset

    d = b.cell
    width, height = b.x1 - b.x0, b.y1 - b.y0
    # node-centred (coupled): sites on both ends of every full line; hex lines laid from
    # the coupled face, as many as fit (coupling.lattice.NodeLattice.counts)
    h = 0.5 * SQ3 * d
    if node_centred and b.packing == "square":
        nx = int(round(width / d)) + (0 if periodic else 1)
        ny = int(round(height / d)) + 1
        return nx * ny, _row_links(nx, periodic) * ny + nx * _row_links(ny, False), \
            "node-centred"
    lattice = "node-centred" if node_centred else b.packing
    if b.packing == "square":
        nx = _lattice_count(width, d, periodic, d)
        ny = _lattice_count(height, d, False, d)
        return nx * ny, _row_links(nx, periodic) * ny + nx * _row_links(ny, False), "square"
    # a shifted coupled line (line_offset 1) makes the lines 0, 2, ... the short ones
    off = line_offset(b.packing, periodic and b.packing == "hex_x", substeps) \
        if node_centred else 0
    if b.packing == "hex_x":
        if node_centred:
            nx = int(round(width / d)) + (0 if periodic else 1)
            rows = int(math.floor(height / h + 1e-9)) + 1
        else:
            nx = _lattice_count(width, d, periodic, d)     # sites of a full row
            rows = _lattice_count(height, h, False, d)
        short = nx if periodic else nx - 1             # the shifted rows
        full, shifted = (rows + 1 - off) // 2, (rows + off) // 2
        n = full * nx + shifted * short
        along = full * _row_links(nx, periodic) + shifted * _row_links(short, periodic)
        return n, along + (rows - 1) * 2 * max(short, 0), lattice
    if node_centred:
        cols = int(math.floor(width / h + 1e-9)) + 1
        ny = int(round(height / d)) + 1
    else:
        cols = _lattice_count(width, h, periodic, d)   # hex_y: columns along x
        ny = _lattice_count(height, d, False, d)
    full, shifted = (cols + 1 - off) // 2, (cols + off) // 2
    n = full * ny + shifted * (ny - 1)
    along = full * _row_links(ny, False) + shifted * _row_links(ny - 1, False)
    gaps = cols if periodic and cols > 2 else cols - 1
    return n, along + max(gaps, 0) * 2 * max(ny - 1, 0), lattice


def _touches(a, b, tol):
    """Whether two blocks share a stretch of an edge (positive length)."""
    x_overlap = min(a.x1, b.x1) - max(a.x0, b.x0) > tol
    y_overlap = min(a.y1, b.y1) - max(a.y0, b.y0) > tol
    return (x_overlap and (abs(a.y0 - b.y1) < tol or abs(a.y1 - b.y0) < tol)) or \
        (y_overlap and (abs(a.x0 - b.x1) < tol or abs(a.x1 - b.x0) < tol))


def _grid_parts(job):
    """Connected groups of grid blocks (edge contact) and their bounding rectangles."""
    grids = [i for i, b in enumerate(job.blocks) if b.kind == "grid"]
    h = job.grid_cell
    parent = {i: i for i in grids}

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a in grids:
        for b in grids:
            if a < b and _touches(job.blocks[a], job.blocks[b], 1e-9 * h):
                parent[root(a)] = root(b)
    groups = {}
    for i in grids:
        groups.setdefault(root(i), []).append(i)
    x_lo, x_hi, _, _ = job.bounds
    parts = []
    for members in groups.values():
        bl = [job.blocks[i] for i in members]
        x0, x1 = min(b.x0 for b in bl), max(b.x1 for b in bl)
        y0, y1 = min(b.y0 for b in bl), max(b.y1 for b in bl)
        periodic = bool(job.periodic_x and abs(x0 - x_lo) <= 1e-9 * h
                        and abs(x1 - x_hi) <= 1e-9 * h)
        parts.append(PartSize(tuple(sorted(members)), x0, x1, int(round((x1 - x0) / h)),
                              int(round((y1 - y0) / h)), periodic))
    return sorted(parts, key=lambda p: p.blocks)


def _dt_max(job):
    """Upper bound of the time step, s: courant * min over blocks of cell / c_p (the grid's
    limit includes its viscosity and is smaller; the automata's includes rotation), the
    automata's times ``mca.substeps`` (sub-cycling lets the grid step that much longer)."""
    limit = math.inf
    for b in job.blocks:
        cps = [job.material(b.material).cp]
        if b.contact is not None:
            cps.append(job.material(b.contact.material).cp)
        sub = job.mca.substeps if b.kind == "mca" else 1
        limit = min(limit, sub * b.cell / max(cps))
    return job.time.courant * limit


def count(job) -> JobSizes:
    """Count the items of ``job`` without building anything; raises JobError (key named,
    ``job.source`` first) for counts that overflow (see the module docstring)."""
    try:
        return _count(job)
    except JobError as err:
        raise err.with_source(job.source) from None


def _count(job) -> JobSizes:
    parts = _grid_parts(job) if job.grid_cell is not None else []
    part_of = {i: p for p in parts for i in p.blocks}
    x_lo, x_hi, y_lo, y_hi = job.bounds
    blocks = []
    tol_of = lambda a, b: 1e-9 * min(a.cell, b.cell)           # noqa: E731
    for i, b in enumerate(job.blocks):
        if b.kind == "grid":
            p = part_of[i]
            zones = b.nx * b.ny
            nodes = p.nodes * zones // max(p.zones, 1)
            blocks.append(BlockSize(i, b.name, "grid", "grid", b.x0, b.x1, zones=zones,
                                    nodes=nodes))
            continue
        periodic = bool(job.periodic_x and abs(b.x0 - x_lo) < 1e-12
                        and abs(b.x1 - x_hi) < 1e-12)
        node_centred = any(g.kind == "grid" and _touches(b, g, tol_of(b, g))
                           for g in job.blocks)
        n, pairs, lattice = _mca_counts(b, periodic, node_centred, job.mca.substeps)
        cand = 0
        if job.mca.contacts:
            cand = int(n * _shell_candidates(b.packing, job.mca.skin))
        blocks.append(BlockSize(i, b.name, "mca", lattice, b.x0, b.x1, automata=n,
                                pairs=pairs, candidates=cand))
    for bs in blocks:
        for what, value in (("automata", bs.automata), ("pairs", bs.pairs + bs.candidates),
                            ("zones", bs.zones)):
            if value > MAX_COUNT:
                raise JobError(f"block '{bs.name}' would have {_big(value)} {what}: more than "
                               "2**53, the most this code counts exactly (counts are summed "
                               "over ranks in float64); use a larger cell",
                               key=f"blocks[{bs.index}].cell", value=job.blocks[bs.index].cell)
    domain_cells = 0
    if job.grid_cell is not None:
        h = job.grid_cell
        domain_cells = int(round((x_hi - x_lo) / h)) * int(round((y_hi - y_lo) / h))
        if domain_cells > MAX_COUNT:
            i = next(k for k, b in enumerate(job.blocks) if b.kind == "grid")
            raise JobError(f"the grid's cell map would have {_big(domain_cells)} cells over the "
                           "domain: more than 2**53; use a larger cell",
                           key=f"blocks[{i}].cell", value=h)
    dt_max = _dt_max(job)
    if job.time.steps is not None:
        steps = job.time.steps
    else:
        if not (dt_max > 0.0 and math.isfinite(dt_max)):
            raise JobError(f"the time step would be {dt_max:g} s (courant x cell / c_p); "
                           "check the cells, the materials' wave speeds and time.courant",
                           key="time.courant", value=job.time.courant)
        ratio = job.time.end / dt_max
        steps = math.ceil(ratio) if math.isfinite(ratio) else math.inf
        if steps > MAX_STEPS:
            raise JobError(f"needs at least {_big(steps) if steps != math.inf else 'infinitely many'} steps of dt <= "
                           f"{dt_max:.3g} s: more than 2**52, beyond which t + dt == t in "
                           "float64 and the run could not reach its end; shorten the run "
                           "or coarsen the cells", key="time.end", value=job.time.end)
    if job.time.steps is not None and job.time.steps > MAX_STEPS:
        raise JobError("more than 2**52 steps: beyond that t + dt == t in float64",
                       key="time.steps", value=job.time.steps)
    return JobSizes(tuple(blocks), tuple(parts), domain_cells, int(steps), dt_max)


# ---------------------------------------------------------------------------------------
# memory
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MemoryEstimate:
    """Estimated peak memory of one rank, bytes: ``per_rank`` (the largest over the ranks,
    rank 0's checkpoint buffers included), with its parts ``fixed``, ``state`` (that rank's
    strip, ghosts included), ``transient`` (the larger of set-up and checkpoint write),
    ``dump`` (rank 0, ``--dump-state``); ``by_block`` bytes per block index (its state on
    that rank), ``dominant`` the index of the largest."""

    ranks: int
    per_rank: int
    fixed: int
    state: int
    transient: int
    dump: int = 0
    by_block: dict = field(default_factory=dict)
    dominant: int | None = None


def _strip_cuts(job, sizes, ranks):
    """Strip edges (ranks + 1,) at equal cost along x (each block's cost spread evenly over
    its width), the engine's costs per zone and per automaton."""
    from hpc_mca.scenes.assemble import AUTOMATON_COST, ZONE_COST

    x_lo, x_hi, _, _ = job.bounds
    edges = np.unique([x_lo, x_hi] + [e for b in sizes.blocks for e in (b.x0, b.x1)])
    cost = np.zeros(len(edges))
    for b in sizes.blocks:
        c = b.zones * ZONE_COST + b.automata * AUTOMATON_COST
        cost += c * np.clip((edges - b.x0) / (b.x1 - b.x0), 0.0, 1.0)
    targets = cost[-1] * np.arange(ranks + 1) / ranks
    return np.interp(targets, cost, edges)


def _share(b, lo, hi):
    """Fraction of block b's width inside [lo, hi]."""
    return max(0.0, min(hi, b.x1) - max(lo, b.x0)) / (b.x1 - b.x0)


def estimate_memory(job, ranks, sizes: JobSizes | None = None, *,
                    dump_state: bool = False, checkpoint: bool = True) -> MemoryEstimate:
    """Peak memory per rank on ``ranks`` ranks (see the module docstring); ``checkpoint``:
    count a checkpoint write (False: a run that writes none, as tools/bench_scale.py's)."""
    sizes = count(job) if sizes is None else sizes
    ib = _item_bytes()
    ranks = max(int(ranks), 1)
    cuts = _strip_cuts(job, sizes, ranks) if ranks > 1 else np.array(job.bounds[:2])
    d_max = max((b.cell for b in job.blocks if b.kind == "mca"), default=0.0)
    h = job.grid_cell or 0.0
    coupled = any(bs.lattice == "node-centred" for bs in sizes.blocks)
    ghost = (max(1.5 * d_max, h if coupled else 0.0)
             + job.mca.skin * min((b.cell for b in job.blocks if b.kind == "mca"),
                                  default=0.0))
    # the margin around a strip within which a rank builds automata
    # (scenes.assemble._attach_automata: a grid cell + 2 automata + the skin)
    margin = h + 2.0 * d_max + job.mca.skin * min((b.cell for b in job.blocks
                                                   if b.kind == "mca"), default=0.0)
    from hpc_mca.parallel.prefix import CHUNK_KEYS
    setup_fixed = sizes.domain_cells * ib["domain_cell"]
    ckpt_global = min(sizes.automata, CHUNK_KEYS) * ib["checkpoint_automaton_chunk"]
    largest = max([b.automata * 8 for b in sizes.blocks]
                  + [b.zones * ib["zone"] for b in sizes.blocks] + [0])
    root_buffers = min(3 * CHUNK_BYTES, 3 * largest)
    fixed = FIXED_PROCESS_BYTES if sizes.automata else FIXED_GRID_ONLY_BYTES
    worst = None
    for r in range(ranks):
        lo, hi = float(cuts[r]), float(cuts[r + 1])
        state, ckpt_copy, per_block = 0, 0, {}
        selection, search, mca_state = 0.0, 0.0, 0.0
        for b in sizes.blocks:
            f = _share(b, lo, hi)
            if b.kind == "grid":
                p = next(p for p in sizes.parts if b.index in p.blocks)
                ghost_nodes = (3 * (p.ny + 1) * b.zones // max(p.zones, 1)) if ranks > 1 \
                    else 0
                nbytes = (f * b.zones * ib["zone"] + (f * b.nodes + ghost_nodes) * ib["node"]
                          + b.zones * ib["part_zone"])
            else:
                sides = 2 if ranks > 1 else 0
                g = min(1.0, f + sides * ghost / (b.x1 - b.x0)) if f > 0 else 0.0
                pairs = b.pairs + b.candidates
                nbytes = g * b.automata * ib["automaton"] + f * pairs * ib["pair"]
                mca_state += nbytes
                # checkpoint: the owned pairs' state fields, copied once into global order
                ckpt_copy += f * pairs * ib["state_pair"]
                search += g * b.automata * ib["search_automaton"] + \
                    f * pairs * ib["search_pair"]
                # set-up: the rank builds its strip and a margin around it
                sel = min(1.0, f + sides * margin / (b.x1 - b.x0)) if f > 0 else 0.0
                selection += sel * (b.automata * ib["setup_automaton"]
                                    + b.pairs * ib["setup_pair"])
            state += nbytes
            per_block[b.index] = nbytes
        # set-up: the strip's selection is built (with its temporaries) and then taken
        # apart field by field into the rank's local system (mca.distributed: one copy
        # at a time), whose first neighbour search follows; the larger of the two peaks,
        # less the local system counted in the state
        setup_r = setup_fixed + max(selection - mca_state, search)
        # checkpoint: the pairs in global order, the chunked prefix sums of the pair rows;
        # the grid in blocks of <= CHUNK_BYTES, gathered on rank 0 (measured: 5e5 zones,
        # 2 steps: 317 MiB without a checkpoint, 554 with one)
        ckpt_r = ckpt_copy + ckpt_global + (root_buffers if r == 0 else 0)
        if not checkpoint:
            ckpt_r = 0
        transient = max(setup_r, ckpt_r)
        total = fixed + state + transient
        if worst is None or total > worst[0]:
            worst = (total, state, transient, per_block)
    total, state, transient, per_block = worst
    dump = 0
    if dump_state:                           # rank 0 gathers and assembles the whole state
        dump = 2 * sum(b.zones * ib["zone"] + b.nodes * ib["node"]
                       + b.automata * ib["state_automaton"] + b.pairs * ib["state_pair"]
                       for b in sizes.blocks)
    dominant = max(per_block, key=per_block.get) if per_block else None
    return MemoryEstimate(ranks, int(total + dump), fixed, int(state),
                          int(transient), int(dump),
                          {k: int(v) for k, v in per_block.items()}, dominant)


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB'; binary units up to EiB."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            break
        n /= 1024.0
    if unit == "PiB" and abs(n) >= 1024:
        return f"{n / 1024:.3g} EiB"
    return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"


# ---------------------------------------------------------------------------------------
# available memory
# ---------------------------------------------------------------------------------------
def _read_int(path):
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    if not text or text == "max":
        return None
    try:
        return int(text)
    except ValueError:
        return None


def _cgroup_limit():
    """(limit, usage) of this process's memory cgroup in bytes (v2, then v1), or None."""
    try:
        with open("/proc/self/cgroup") as f:
            lines = f.read().splitlines()
    except OSError:
        lines = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) == 3 and parts[0] == "0" and parts[1] == "":          # cgroup v2
            base = os.path.join("/sys/fs/cgroup", parts[2].lstrip("/"))
            limit = _read_int(os.path.join(base, "memory.max"))
            if limit is not None:
                return limit, _read_int(os.path.join(base, "memory.current")) or 0
    limit = _read_int("/sys/fs/cgroup/memory/memory.limit_in_bytes")           # cgroup v1
    if limit is not None and limit < 2**60:            # v1 writes "no limit" as ~2**63
        return limit, _read_int("/sys/fs/cgroup/memory/memory.usage_in_bytes") or 0
    return None


def available_memory() -> tuple[int | None, str]:
    """(bytes this machine can still give, where the number comes from): the smaller of
    MemAvailable (/proc/meminfo) and the memory cgroup's limit less its usage; (None,
    "unknown") where neither can be read."""
    avail, source = None, "unknown"
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail, source = int(line.split()[1]) * 1024, "MemAvailable"
                    break
    except (OSError, ValueError, IndexError):
        pass
    cg = _cgroup_limit()
    if cg is not None:
        limit, used = cg
        left = max(limit - used, 0)
        if avail is None or left < avail:
            avail = left
            source = (f"the memory cgroup's limit of {format_bytes(limit)} less "
                      f"{format_bytes(used)} in use")
    return avail, source


def check_fits(job, ranks, force=False, *, ranks_per_node=None, dump_state=False,
               available=None) -> None:
    """Raise :class:`JobError` (one line) if ``job`` cannot run on ``ranks`` ranks here.

    Sizes that overflow (see the module docstring) are refused always; the memory estimate
    is compared with what this machine has (:func:`available_memory`, or ``available`` =
    (bytes, source) given) for the ``ranks_per_node`` ranks that share it (default: all
    ``ranks``), unless ``force``. The message states the estimate, the available memory
    and the block that takes most of it.
    """
    sizes = count(job)
    if force:
        return
    est = estimate_memory(job, ranks, sizes, dump_state=dump_state)
    avail, source = available_memory() if available is None else available
    if avail is None:
        return
    local = max(1, min(int(ranks_per_node or ranks), int(ranks)))
    need = est.per_rank * local
    if need <= avail:
        return
    b = job.blocks[est.dominant] if est.dominant is not None else None
    bs = sizes.blocks[est.dominant] if est.dominant is not None else None
    here = (f"~{format_bytes(est.per_rank)} per rank, {format_bytes(need)} for the {local} "
            f"ranks on this machine" if local > 1 else
            f"~{format_bytes(est.per_rank)} on {ranks} rank(s)")
    if bs is not None:
        items = (f"{_big(bs.automata)} automata and {_big(bs.pairs + bs.candidates)} pairs"
                 if bs.kind == "mca" else f"{_big(bs.zones)} zones")
        what = (f"block '{b.name}' ({items}) takes "
                f"{100.0 * est.by_block[est.dominant] / max(est.per_rank, 1):.0f} % of it")
    else:
        what = "the fixed cost of a process"
    advice = "use more ranks or a larger cell"
    problem = (f"the run needs {here}: {what}; {format_bytes(avail)} is available "
               f"({source}); {advice}, or {FORCE_HINT}")
    if b is None:
        raise JobError(problem, source=job.source)
    raise JobError(problem, source=job.source, key=f"blocks[{est.dominant}].cell", value=b.cell)


def describe_memory(est: MemoryEstimate) -> str:
    """One line for ``hpc-mca check``: the estimate and its parts."""
    dump = f" + {format_bytes(est.dump)} --dump-state gather on rank 0" if est.dump else ""
    return (f"memory ~{format_bytes(est.per_rank)} per rank on {est.ranks} rank(s) "
            f"(process {format_bytes(est.fixed)} + state {format_bytes(est.state)} + set-up "
            f"or checkpoint {format_bytes(est.transient)}{dump})")
