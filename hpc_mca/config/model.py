"""The validated job, as frozen dataclasses.  All quantities in SI units (m, s, kg, Pa).

These objects are built by :func:`hpc_mca.config.parse_job`, which guarantees the
invariants stated in the docstrings (positive sizes, valid materials, blocks that tile a
rectangle, ...).  They are immutable, hashable and picklable (safe to MPI-broadcast).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .history import History

__all__ = ["Material", "Block", "Boundary", "Sensor", "TimeSpec", "GridOptions",
           "OutputSpec", "CheckpointSpec", "MCAOptions", "ContactSurface", "Job", "BLOCK_KINDS", "PACKINGS", "GRID_MODELS", "SIDES", "BOUNDARY_TYPES"]

BLOCK_KINDS = ("grid", "mca")
"""``grid``: Wilkins finite-difference zones; ``mca``: movable cellular automata."""
PACKINGS = ("square", "hex_x", "hex_y")
"""Automaton packings of an ``mca`` block."""
GRID_MODELS = ("lagrangian", "linear")
"""Zone models of a ``grid`` block: Wilkins' finite-strain Lagrangian zone, or the
linear-elastic small-strain zone of :mod:`hpc_mca.grid.linear` (the far field)."""
SIDES = ("left", "right", "bottom", "top")
"""Sides of the domain rectangle (left: x = x_min, bottom: y = y_min)."""
BOUNDARY_TYPES = ("free", "fixed", "velocity", "traction")
"""Boundary condition types; sides or parts of sides not listed are free."""


@dataclass(frozen=True)
class Material:
    """Isotropic elastic(-plastic) material, plane strain.

    name : unique name
    density : rho, kg/m^3, > 0
    young : E, Pa, > 0
    poisson : nu, in (-1, 0.5)
    yield_stress : sigma_y, Pa, > 0; ``inf`` = purely elastic (the default)
    hardening : linear hardening modulus H, Pa, >= 0 (default 0 = perfectly plastic)

    Used by automata only (docs/theory.md#fracture):
    fracture : link-breaking criterion "none" | "drucker_prager" (tensile_strength and
        compressive_strength) | "stress_intensity" (critical_stress_intensity) |
        "pair_strain" (break_distance, m)
    friction : Coulomb coefficient of unlinked contacts, >= 0
    bondable : whether contacts of this material may bond (cold welding)
    bond_stress : compressive normal stress that bonds a contact, Pa (inf = never)
    bond_overlap : overlap that bonds a contact, m (inf = never)
    bond_slip_velocity : bonding only below this tangential slip rate, m/s (inf = any)
    weld_factor : strength of a new weld relative to the material, in (0, 1]
    overlap_limit : automata closer than this fraction of their size stop the run
    pair_damping : rate beta (1/s) of the viscous damping of the relative velocity of linked
        automata (both of damped materials): the automata's counterpart of the grid's
        artificial viscosity, acting on lattice-scale vibration; 0 = none
    """

    name: str
    density: float
    young: float
    poisson: float
    yield_stress: float = math.inf
    hardening: float = 0.0
    fracture: str = "none"
    tensile_strength: float = math.inf
    compressive_strength: float = math.inf
    critical_stress_intensity: float = math.inf
    break_distance: float = math.inf
    friction: float = 0.3
    bondable: bool = False
    bond_stress: float = math.inf
    bond_overlap: float = math.inf
    bond_slip_velocity: float = math.inf
    weld_factor: float = 1.0
    overlap_limit: float = 0.5
    pair_damping: float = 0.0

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)), Pa."""
        return self.young / (2.0 * (1.0 + self.poisson))

    @property
    def bulk_modulus(self) -> float:
        """K = E / (3 (1 - 2 nu)), Pa (3-D bulk modulus)."""
        return self.young / (3.0 * (1.0 - 2.0 * self.poisson))

    @property
    def lame_lambda(self) -> float:
        """Lame lambda = K - 2G/3, Pa."""
        return self.bulk_modulus - 2.0 * self.shear_modulus / 3.0

    @property
    def p_modulus(self) -> float:
        """P-wave (constrained) modulus M = lambda + 2G, Pa."""
        return self.lame_lambda + 2.0 * self.shear_modulus

    @property
    def cp(self) -> float:
        """Longitudinal wave speed sqrt(M / rho), m/s (plane strain)."""
        return math.sqrt(self.p_modulus / self.density)

    @property
    def cs(self) -> float:
        """Shear wave speed sqrt(G / rho), m/s."""
        return math.sqrt(self.shear_modulus / self.density)

    @property
    def is_elastic(self) -> bool:
        """True when ``yield_stress`` is infinite (no plasticity)."""
        return math.isinf(self.yield_stress)


@dataclass(frozen=True)
class ContactSurface:
    """A rough contact surface inside an mca block (the friction contact spot).

    The surface is y_s(x) = y + amplitude sin(2 pi x / wavelength + phase); links between
    automata on opposite sides of it are removed at start (the two bodies touch there as
    unlinked contacts), and automata within ``layer`` of it get ``material`` (the surface
    material, with its own breaking and bonding rules).

    y : mean height of the surface, m; amplitude : roughness amplitude, m (>= 0);
    wavelength : roughness wavelength lambda_r, m (> 0); phase : rad;
    material : name of the surface material; layer : thickness of the surface layer on
    each side, m (>= 0).
    """

    y: float
    amplitude: float
    wavelength: float
    phase: float
    material: str
    layer: float

    def height(self, x):
        """y_s(x), m."""
        import numpy as np
        return self.y + self.amplitude * np.sin(2.0 * np.pi * np.asarray(x) / self.wavelength
                                                + self.phase)


@dataclass(frozen=True)
class Block:
    """A rectangle of the domain filled with grid zones or automata of one material.

    kind : ``"grid"`` or ``"mca"``
    material : name of a :class:`Material` of the job
    x0 < x1, y0 < y1 : extent, m
    cell : zone size (grid) or automaton size (mca), m; the extent is a whole number of cells
    packing : ``"square" | "hex_x" | "hex_y"`` for mca blocks, None for grid blocks
    contact : rough contact surface of an mca block, or None
    model : zone model of a grid block, ``"lagrangian"`` (the default: Wilkins zones) or
        ``"linear"`` (fixed reference geometry, small strain, no plasticity; the run stops
        if a zone leaves that range); None for mca blocks
    """

    name: str
    kind: str
    material: str
    x0: float
    x1: float
    y0: float
    y1: float
    cell: float
    packing: str | None = None
    contact: "ContactSurface | None" = None
    model: str | None = None

    @property
    def nx(self) -> int:
        """Number of cells along x, round((x1 - x0) / cell)."""
        return int(round((self.x1 - self.x0) / self.cell))

    @property
    def ny(self) -> int:
        """Number of cells along y, round((y1 - y0) / cell)."""
        return int(round((self.y1 - self.y0) / self.cell))

    @property
    def width(self) -> float:
        """x1 - x0, m."""
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        """y1 - y0, m."""
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        """Width * height, m^2."""
        return self.width * self.height

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1), m."""
        return (self.x0, self.x1, self.y0, self.y1)


@dataclass(frozen=True)
class Boundary:
    """A boundary condition on the segment ``[a, b]`` of one side of the domain.

    side : ``"left" | "right" | "bottom" | "top"``
    type : ``"free" | "fixed" | "velocity" | "traction"``
    a < b : segment, m (x range on bottom/top, y range on left/right)
    vx, vy : velocity histories, m/s (type velocity only; a None component is free)
    tx, ty : traction histories, Pa = force per unit area (type traction only; a None
        component is traction-free).  For ``fixed`` and ``free`` all four are None.
    """

    side: str
    type: str
    a: float
    b: float
    vx: History | None = None
    vy: History | None = None
    tx: History | None = None
    ty: History | None = None

    @property
    def normal_axis(self) -> str:
        """``"x"`` for left/right sides, ``"y"`` for bottom/top."""
        return "x" if self.side in ("left", "right") else "y"

    def contains(self, s: float, tol: float = 0.0) -> bool:
        """True if the coordinate ``s`` along the side lies in ``[a - tol, b + tol]``."""
        return self.a - tol <= s <= self.b + tol


@dataclass(frozen=True)
class Absorber:
    """A damping layer along one side of the domain (stands in for a body that goes on).

    In the band within ``thickness`` (m) of ``side`` every grid node and free automaton
    velocity is relaxed towards the reference velocity (``vx``, ``vy``: histories in m/s,
    default zero) at the rate alpha(s) = rate (1 - s/thickness)^2 (1/s), s = distance from
    the side in the reference configuration (grid) or now (automata):
    v <- (v + alpha dt v_ref) / (1 + alpha dt) each step, implicit and stable for any rate. A wave that crosses
    the layer and comes back keeps exp(-rate thickness / (3 c)) of its amplitude (the
    damping acts on the kinetic half of its energy; the taper itself reflects far less when
    the layer spans a few wavelengths). It leaves static loads alone. On a side that is held
    still the reference is zero; on a driven side it is the drive's velocity, so that the
    layer damps the vibrations of the body and not its sliding.
    """

    side: str
    thickness: float
    rate: float
    vx: History | float = 0.0
    vy: History | float = 0.0


@dataclass(frozen=True)
class Sensor:
    """A point probe at ``(x, y)``, m, inside the (closed) domain rectangle."""

    name: str
    x: float
    y: float


@dataclass(frozen=True)
class TimeSpec:
    """Time stepping.  Exactly one of ``end`` (s, > 0) and ``steps`` (> 0) is not None.

    courant : safety factor on the explicit stable step (dt = courant * h / c_p on the
        grid), in (0, 1.0] for grid-only jobs, (0, 0.8] when any block is mca.
    """

    end: float | None
    steps: int | None
    courant: float


@dataclass(frozen=True)
class GridOptions:
    """Numerics of the Wilkins grid blocks (all dimensionless).

    viscosity_quadratic : C_Q >= 0 of the artificial viscosity (typical 2.0)
    viscosity_linear : C_L >= 0 (typical 0.05-0.1)
    hourglass : Flanagan-Belytschko viscous hourglass coefficient kappa in [0, 0.5]
    """

    viscosity_quadratic: float = 0.0
    viscosity_linear: float = 0.0
    hourglass: float = 0.0


@dataclass(frozen=True)
class OutputSpec:
    """Where and how often to write.

    dir : output directory (relative paths are relative to the working directory)
    sensor_interval : steps between sensor samples, >= 1
    progress_interval : steps between progress lines, >= 0 (0 = automatic)
    snapshot_interval : simulated seconds between field snapshots, 0 = none
    snapshot_times : explicit simulated times of field snapshots, s
    """

    dir: str = "output"
    sensor_interval: int = 1
    progress_interval: int = 0
    snapshot_interval: float = 0.0
    snapshot_times: tuple = ()


@dataclass(frozen=True)
class MCAOptions:
    """Numerics of the automata.

    skin : neighbour-list skin as a fraction of the automaton size, > 0
    inertia : moment of inertia of an automaton, "polygon" (its cell) or "disc"
    contacts : search for new contacts between unlinked automata
    substeps : MCA sub-steps per grid step (sub-cycling, docs/theory.md#the-coupled-step), 1..16: the grid
        steps at up to ``substeps`` x the automata's stable step; coupled automata move
        kinematically in between and return their time-averaged force
    interface_damping : rate (1/s) at which free automata next to a grid interface relax
        towards the velocity of the coupled automaton at the foot of their normal to it
        (coupling.band), 0 = off: it takes out the sub-grid motion that a coarser grid
        cannot carry away and would reflect into the automata
    interface_band : thickness of that band, m; 0 = three automaton sizes
    velocity_noise : standard deviation (m/s) of random initial velocities of the free
        automata, 0 = none (scenes.build.add_velocity_noise): independent realisations
        of a chaotic run
    seed : seed of that random field, integer >= 0
    rebalance : on several ranks, re-cut the automata strips when the estimated cost of the
        busiest rank over the mean exceeds this (checked every 200 steps; 0 = never; the
        results do not change, engine.rebalance)
    """

    skin: float = 0.1
    inertia: str = "polygon"
    contacts: bool = True
    substeps: int = 1
    interface_damping: float = 0.0
    interface_band: float = 0.0
    velocity_noise: float = 0.0
    seed: int = 0
    rebalance: float = 1.25


@dataclass(frozen=True)
class CheckpointSpec:
    """When and where to write restart checkpoints (all cadences may be combined).

    every_steps : steps between checkpoints, 0 = off
    every_time : simulated seconds between checkpoints, 0 = off
    every_wall : wall-clock seconds between checkpoints, 0 = off
    keep : how many valid checkpoints to keep (the newest ones), >= 1
    method : "auto" (MPI-IO when h5py has it and there are several ranks), "mpio", "gather"
    dir : checkpoint directory; "" = ``<output dir>/checkpoints``
    """

    every_steps: int = 0
    every_time: float = 0.0
    every_wall: float = 0.0
    keep: int = 3
    method: str = "auto"
    dir: str = ""

    @property
    def enabled(self) -> bool:
        return self.every_steps > 0 or self.every_time > 0 or self.every_wall > 0


@dataclass(frozen=True)
class Job:
    """A complete, validated job.

    name, description : from ``[job]`` (name defaults to the file stem of ``source``)
    source : file name the job came from (used in messages)
    text : the raw TOML text (for provenance in output files)
    time, periodic_x, materials, blocks, grid, boundaries, sensors, output : the sections

    The domain is the bounding box of the blocks, which tile it exactly.
    """

    name: str
    description: str
    source: str
    text: str = field(repr=False)
    time: TimeSpec
    periodic_x: bool
    materials: tuple[Material, ...]
    blocks: tuple[Block, ...]
    grid: GridOptions
    boundaries: tuple[Boundary, ...]
    sensors: tuple[Sensor, ...]
    output: OutputSpec
    checkpoint: CheckpointSpec = CheckpointSpec()
    mca: MCAOptions = MCAOptions()
    absorbers: tuple[Absorber, ...] = ()

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Domain rectangle (x0, x1, y0, y1), m: bounding box of all blocks."""
        return (min(b.x0 for b in self.blocks), max(b.x1 for b in self.blocks),
                min(b.y0 for b in self.blocks), max(b.y1 for b in self.blocks))

    def material(self, name: str) -> Material:
        """The material called ``name`` (KeyError if none)."""
        return self.materials[self.material_index(name)]

    def material_index(self, name: str) -> int:
        """Index of material ``name`` in :attr:`materials` (KeyError if none)."""
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise KeyError(f"no material {name!r}; defined: "
                       + ", ".join(m.name for m in self.materials))

    @property
    def grid_blocks(self) -> tuple[Block, ...]:
        """Blocks of kind ``grid``, in file order."""
        return tuple(b for b in self.blocks if b.kind == "grid")

    @property
    def mca_blocks(self) -> tuple[Block, ...]:
        """Blocks of kind ``mca``, in file order."""
        return tuple(b for b in self.blocks if b.kind == "mca")

    @property
    def grid_cell(self) -> float | None:
        """The common zone size of all grid blocks (that of the first), m; None if none."""
        grids = self.grid_blocks
        return grids[0].cell if grids else None

    @property
    def has_mca(self) -> bool:
        """True if any block is of kind ``mca``."""
        return any(b.kind == "mca" for b in self.blocks)

    def sensor(self, name: str) -> Sensor:
        """The sensor called ``name`` (KeyError if none)."""
        for s in self.sensors:
            if s.name == name:
                return s
        raise KeyError(name)

    def describe(self) -> str:
        """Multi-line human summary (for ``hpc-mca check``)."""
        x0, x1, y0, y1 = self.bounds
        t = self.time
        run = f"end = {t.end:g} s" if t.end is not None else f"steps = {t.steps}"
        lines = [f"job {self.name!r} ({self.source})",
                 f"  domain x in [{x0:g}, {x1:g}] m, y in [{y0:g}, {y1:g}] m"
                 + (", periodic in x" if self.periodic_x else ""),
                 f"  time: {run}, courant = {t.courant:g}"]
        for m in self.materials:
            ys = "elastic" if m.is_elastic else f"yield {m.yield_stress:g} Pa, H {m.hardening:g} Pa"
            lines.append(f"  material {m.name!r}: rho {m.density:g} kg/m^3, E {m.young:g} Pa, "
                         f"nu {m.poisson:g}, cp {m.cp:.1f} m/s, cs {m.cs:.1f} m/s, {ys}")
        for b in self.blocks:
            pk = f", packing {b.packing}" if b.packing else ""
            pk += ", linear zones" if b.model == "linear" else ""
            lines.append(f"  block {b.name!r}: {b.kind} {b.material!r} x in [{b.x0:g}, "
                         f"{b.x1:g}], y in [{b.y0:g}, {b.y1:g}], cell {b.cell:g} m "
                         f"({b.nx} x {b.ny}){pk}")
        for bc in self.boundaries:
            comps = ", ".join(f"{c} = {getattr(bc, c).describe()}"
                              for c in ("vx", "vy", "tx", "ty") if getattr(bc, c) is not None)
            lines.append(f"  boundary {bc.side} [{bc.a:g}, {bc.b:g}]: {bc.type}"
                         + (f" ({comps})" if comps else ""))
        for s in self.sensors:
            lines.append(f"  sensor {s.name!r} at ({s.x:g}, {s.y:g})")
        lines.append(f"  output dir {self.output.dir!r}, sensor every "
                     f"{self.output.sensor_interval} step(s)")
        return "\n".join(lines)
