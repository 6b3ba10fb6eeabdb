"""Build a run from a validated job: the decomposition, grid, automata, coupling, damping
layers, interface band, friction monitor and sensors of one rank, wired through constructors.

:func:`assemble` is the one place where a job becomes a model (``hpc-mca run`` and ``hpc-mca
check`` both call it), and every error it raises is an input error (:class:`AssemblyError`,
one line naming the job key): a job that ``run`` refuses, ``check`` refuses the same way.
:func:`check_ranks` adds the checks that depend on the rank count without building anything.
"""
from dataclasses import dataclass, field

import numpy as np

from hpc_mca.engine.histories import HistoryTable
from hpc_mca.grid.solver import GridError, GridSolver
from hpc_mca.parallel.decomposition import Decomposition
from hpc_mca.scenes.build import SceneError, column_costs, grid_parts, material_table
from hpc_mca.scenes import strip_automata as SA

# per-item cost estimates for the strip decomposition, s per step (measured kernel rates:
# ~1.5e7 zone-steps/s and ~5e6 automaton-steps/s per core, tools/bench_*.py)
ZONE_COST = 1.0 / 1.5e7
AUTOMATON_COST = 1.0 / 5.0e6


class AssemblyError(ValueError):
    """The job describes a run that cannot be built (one-line message)."""


@dataclass
class Model:
    """Everything one rank holds of a run (built by :func:`assemble`)."""
    job: object
    world: object
    decomp: Decomposition
    histories: HistoryTable
    grid: GridSolver
    mca: object = None
    coupling: object = None
    absorbers: object = None
    band: object = None
    friction: object = None
    sensors: object = None
    dt_grid0: float = np.inf        # stable step of the grid at the start (before C), s
    dt_mca: float = np.inf          # stable step of the automata (before C), s
    grid_follow: bool = False       # periodic grid parts: columns follow their positions
    follow_interval: int = 20
    histories_arrays: tuple = ()
    empty_mca: tuple = ()
    empty_band: tuple = ()
    empty_cpl: tuple = ()
    empty_abs: tuple = ()
    counts: dict = field(default_factory=dict)

    def release(self):
        """Free the persistent communication requests of the parts (before MPI ends)."""
        self.grid.release()
        if self.mca is not None:
            self.mca.release()

    def state_parts(self):
        """The stateful parts, in checkpoint order: (name, part) with the protocol
        ``state_attrs()``, ``datasets()``, ``restore(read[, attrs])``."""
        out = [("grid", self.grid)]
        if self.mca is not None:
            out.append(("mca", self.mca))
        return out


def _empty_mca():
    """(MCA, MX, MBC) bundles of a run without automata (typed like real ones)."""
    from hpc_mca.mca import kernels as K
    from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS
    from hpc_mca.mca.materials import Material, MaterialTable

    a = {k: np.zeros(0, dtype=v[0]) for k, v in AUTOMATON_FIELDS.items()}
    p = {k: np.zeros(0, dtype=v[0]) for k, v in PAIR_FIELDS.items()}
    mt = MaterialTable([Material.from_E_nu(1.0, 0.25, 1.0)])
    A = tuple(a[k] for k in K.DRIVER_A)
    P = tuple(p[k] for k in K.DRIVER_P)
    C = (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int8))
    M = tuple(getattr(mt, k) for k in K.DRIVER_M)
    B = (np.zeros(12), 0, 0)
    z = np.zeros(0, np.int64)
    f = np.zeros(0)
    MX = (mt.damp, 0, False, 0, False, np.zeros(2, np.int64))
    MBC = (z, z, z, z, z, z, f, np.zeros((0, 2), np.int8), f, f, f)
    return (A, P, C, M, B), MX, MBC


def assemble(job, world, ranks_for_check=None):
    """The model of this rank. Raises AssemblyError for a job that cannot be built."""
    try:
        return _assemble(job, world)
    except (SceneError, GridError) as exc:
        raise AssemblyError(str(exc)) from None
    except AssemblyError:
        raise
    except Exception as exc:                  # errors of the builders named as such
        from hpc_mca.coupling.interface import CouplingError
        from hpc_mca.mca.system import MCAError
        if isinstance(exc, (MCAError, CouplingError)):
            raise AssemblyError(str(exc)) from None
        raise


def _assemble(job, world):
    from hpc_mca.coupling.band import empty_bundle as empty_band
    from hpc_mca.coupling.interface import empty_bundle as empty_cpl
    from hpc_mca.engine.absorbers import Absorbers
    from hpc_mca.engine.sensors import Sensors

    mats = material_table(job)
    geoms = grid_parts(job)
    # the automata's index rules only (no automaton is built before the strips are cut)
    specs = SA.block_indices(job, geoms) if job.mca_blocks else []
    bounds = job.bounds
    cx, cost = column_costs(geoms, zone_cost=ZONE_COST)
    if specs:
        gx, gn = SA.strip_costs(specs)
        strip = SA.strip_bounds_grouped(bounds[0], bounds[1], cx, cost, gx, gn,
                                        AUTOMATON_COST, world.size, job.periodic_x)
        decomp = Decomposition(bounds, job.periodic_x, strip, world.rank, world.size)
    else:
        decomp = Decomposition.balanced(bounds, job.periodic_x, cx, cost, world.rank,
                                        world.size)
    histories = HistoryTable()
    grid = GridSolver(geoms, mats, job.grid, job.boundaries, bounds, world, decomp, histories)
    model = Model(job=job, world=world, decomp=decomp, histories=histories, grid=grid,
                  grid_follow=any(g.periodic for g in geoms))
    model.empty_mca = _empty_mca()
    model.empty_band = empty_band()
    model.empty_cpl = empty_cpl(len(geoms))
    model.empty_abs = Absorbers.empty_args() + (np.zeros((0, 3), np.int64), np.zeros(0),
                                                np.zeros(0, np.int64), np.zeros((0, 2)))
    mca_gids = {}
    if specs:
        mca_gids = _attach_automata(model, job, world, geoms, specs)
        model.counts["automata"] = SA.total_automata(specs)
    if job.absorbers:
        model.absorbers = Absorbers(job.absorbers, bounds, histories)
    grid.finish_setup()
    model.sensors = Sensors(job.sensors, geoms, mca_gids)
    model.dt_grid0 = grid.initial_dt()
    if model.mca is not None:
        # fixed for the run: min(d/c_p, dt_rot) over all automata (docs/theory.md#automata-stable-time-step)
        local = model.mca.sys.stable_dt(1.0) if model.mca.sys.n else np.inf
        model.dt_mca = float(world.min_array([local])[0])
        _check_pair_damping(job, job.time.courant * model.dt_mca)
    model.histories_arrays = histories.arrays()
    model.counts["zones"] = grid.zone_count()
    return model


def _attach_automata(model, job, world, geoms, specs):
    """The automata of this rank's strip (built here, :mod:`hpc_mca.scenes.strip_automata`)
    and the parts that act on them: coupling, boundaries, friction monitor, interface band.
    The tables that span the job (coupled automata, boundary automata, band) are built from
    the automata near their lines only, identically on every rank. Returns the sensors'
    automata (:func:`_nearest_automata`, searched in the strip as built, before the
    DistributedMCA takes the strip apart as it copies its automata out)."""
    from hpc_mca.coupling.interface import Coupling
    from hpc_mca.engine.friction import FrictionMonitor
    from hpc_mca.mca.boundary import MCABoundaries, boundary_table
    from hpc_mca.mca.distributed import DistributedMCA

    x_lo, x_hi, y_lo, y_hi = job.bounds
    cpl = SA.coupled_selection(job, geoms, specs)
    table = cpl.table if cpl is not None else None
    coupled = table is not None and len(table["gid"])
    if coupled:
        model.decomp.set_coupled(table["gid"], table["part"], table["lc"], geoms)
    h_max = max([g.h for g in geoms] + [0.0])
    d_max = max(s.d for s in specs)
    skin = job.mca.skin * min(s.d for s in specs)
    # owned automata: in the strip, or (coupled) up to a grid cell out of it; their linked
    # partners one automaton further
    margin = h_max + 2.0 * d_max + skin
    strip = SA.build_strip(job, geoms, specs, model.decomp, world.rank, margin)
    bodies = SA.contact_bodies(specs)   # the strip's automata carry side and anchor
    if job.mca.velocity_noise > 0.0:
        SA.add_velocity_noise_local(job, geoms, specs, strip.system.a,
                                    len(table["gid"]) if table is not None else 0,
                                    job.mca.velocity_noise, job.mca.seed)
    if any(b.type != "free" for b in job.boundaries):
        sides = SA.near_lines(job, geoms, specs, [] if job.periodic_x else [x_lo, x_hi],
                              [y_lo, y_hi], 2.0 * d_max).system.a
    else:
        sides = strip.system.a
    boundaries = MCABoundaries(*boundary_table(job, sides), model.histories)
    mca_gids = _nearest_automata(job, world, geoms, model.decomp, strip.system.a)
    system, sides = strip.system, None
    del strip
    model.mca = DistributedMCA(system, world, model.decomp, skin=system.skin,
                               contacts=job.mca.contacts, boundaries=boundaries,
                               min_ghost_width=h_max if table is not None else 0.0,
                               consume=True)
    del system
    if coupled:
        ca = cpl.system.a
        masses = ca["mass"][np.searchsorted(ca["gid"], table["gid"])]
        model.coupling = Coupling(table, geoms, masses)
        model.grid.extra_mass = model.coupling.add_masses
    if bodies is not None:
        model.friction = FrictionMonitor(model.mca, world, SA.total_automata(specs),
                                         x_hi - x_lo)
    rate = job.mca.interface_damping
    if rate > 0.0:
        if model.coupling is None:
            raise AssemblyError(f"mca.interface_damping = {rate:g}: the job has no "
                                "automata coupled to a grid part; allowed only with a "
                                "grid-automata interface (or 0)")
        from hpc_mca.coupling.band import InterfaceBand, band_table
        ca = cpl.system.a
        thickness = job.mca.interface_band or 3.0 * float(ca["d"][ca["coupled"] != 0].max())
        xl = [f.line for s in specs for f in s.faces if f.axis == "y"]
        yl = [f.line for s in specs for f in s.faces if f.axis == "x"]
        band = SA.near_lines(job, geoms, specs, xl, yl, thickness + d_max)
        model.band = InterfaceBand(band_table(band.system.a, thickness, rate))
    return mca_gids


def _nearest_automata(job, world, geoms, decomp, a):
    """Sensor index -> gid of the automaton nearest to it, for sensors outside the grid
    (collective): each rank searches the automata whose centre lies in its strip, the
    nearest over all ranks wins, the smaller gid on a tie (as the search over the whole job
    in gid order, hpc_mca.engine.sensors.nearest_automata)."""
    from hpc_mca.grid.probe import locate

    mine = decomp.owner_of(a["x"]) == world.rank
    x, y, gid = a["x"][mine], a["y"][mine], a["gid"][mine]
    best = {}
    for s, sen in enumerate(job.sensors):
        if locate(geoms, sen.x, sen.y) is not None:
            continue
        if len(x):
            k = int(np.argmin((x - sen.x) ** 2 + (y - sen.y) ** 2))
            best[s] = (float((x[k] - sen.x) ** 2 + (y[k] - sen.y) ** 2), int(gid[k]))
    out = {}
    for row in world.allgather(best):
        for s, cand in row.items():
            if s not in out or cand < out[s]:
                out[s] = cand
    return {s: g for s, (_, g) in out.items()}


def _check_pair_damping(job, dt):
    """beta dt of every damped material within the stable bound of mca.damping."""
    from hpc_mca.mca.damping import STABLE_BETA_DT

    for k, m in enumerate(job.materials):
        if m.pair_damping * dt > STABLE_BETA_DT:
            raise AssemblyError(
                f"materials[{k}].pair_damping = {m.pair_damping:g}: beta dt = "
                f"{m.pair_damping * dt:.3g} at the automata's step dt = {dt:.4g} s; "
                f"allowed beta dt <= {STABLE_BETA_DT} (pair_damping <= "
                f"{STABLE_BETA_DT / dt:.4g} 1/s)")


def check_ranks(job, ranks):
    """The checks that depend on the rank count, without building the run: every rank gets
    grid columns of every periodic part and strips at least as wide as the automata's ghost
    layer. Raises AssemblyError."""
    if ranks <= 1:
        return
    try:
        geoms = grid_parts(job)
        specs = SA.block_indices(job, geoms) if job.mca_blocks else []
    except SceneError as exc:
        raise AssemblyError(str(exc)) from None
    for g in geoms:
        if g.periodic and ranks > g.n_node_cols:
            raise AssemblyError(f"grid part {g.index}: {g.nxz} columns cannot be split over "
                                f"{ranks} ranks (each rank needs at least one column)")
    blocks = job.mca_blocks
    if not blocks:
        return
    cx, cost = column_costs(geoms, zone_cost=ZONE_COST)
    x_lo, x_hi = job.bounds[0], job.bounds[1]
    # the run's own cut (per-column counts of the automata, nothing of the job's size)
    gx, gn = SA.strip_costs(specs)
    strip = SA.strip_bounds_grouped(x_lo, x_hi, cx, cost, gx, gn, AUTOMATON_COST, ranks,
                                    job.periodic_x)
    d_max = max(b.cell for b in blocks)
    h_max = max([g.h for g in geoms] + [0.0])
    touches_grid = bool(geoms)
    width = max(1.5 * d_max, h_max if touches_grid else 0.0) + job.mca.skin * \
        min(b.cell for b in blocks)
    narrowest = float(np.diff(strip).min())
    if narrowest < width:
        raise AssemblyError(f"on {ranks} ranks the strips would be {narrowest:.4g} m wide, "
                            f"narrower than the automata's ghost layer ({width:.4g} m): use "
                            f"at most {max(int((x_hi - x_lo) / width), 1)} ranks")
