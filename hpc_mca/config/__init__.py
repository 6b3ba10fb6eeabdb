"""Job files: load, validate and represent a run (TOML, SI units, schema version 1).

>>> from hpc_mca.config import load_job, JobError
>>> job = load_job("jobs/lamb.toml")          # doctest: +SKIP
>>> job.material("steel").cp                  # doctest: +SKIP

Every problem is a :class:`JobError` whose ``str()`` is one line
``"<source>: <key path>[ = <value>]: <problem>"``, e.g.
``job.toml: materials[0].poisson = 0.6: must be in (-1, 0.5)``.

Schema (units: m, s, kg, Pa; ``*`` = required)::

    [job]          name = str (default: file stem), description = str
    [time]*        end = s > 0  |  steps = int > 0   (exactly one)
                   courant* in (0, 1.0]; (0, 0.8] when any block is mca; (0, 0.75] with
                   [mca] substeps >= 3 where an mca block meets a grid block
    [domain]       periodic_x = bool (default false)
    [[materials]]* name*, density* kg/m^3 > 0, young* Pa > 0, poisson* in (-1, 0.5),
                   yield_stress Pa > 0 (default inf), hardening Pa >= 0 (default 0)
    [[blocks]]*    name (default "block<i>"), kind* "grid"|"mca", material*,
                   x* = [x0, x1], y* = [y0, y1], cell* m > 0 (whole number of cells),
                   packing "square"|"hex_x"|"hex_y" (mca only, default "square"),
                   model "lagrangian"|"linear" (grid only, default "lagrangian":
                   Wilkins zones; "linear": small-strain elastic zones, grid.linear)
                   -> blocks tile their bounding box (the domain) without overlap; grid
                   blocks share one cell and lie on the lattice x_min + k*cell, y_min + k*cell
    [grid]         viscosity_quadratic >= 0, viscosity_linear >= 0, hourglass in [0, 0.5]
    [[boundaries]] side* "left"|"right"|"bottom"|"top", type* "free"|"fixed"|"velocity"|
                   "traction", range = [a, b] (default whole side),
                   vx/vy (velocity, m/s), tx/ty (traction, Pa): histories (see history.py)
    [[sensors]]    name*, x*, y* inside the domain
    [[absorbers]]  side* (one per side, not a periodic one), thickness* m in (0, extent],
                   rate* 1/s > 0: damping layer alpha = rate (1 - s/thickness)^2
    [output]       dir (default "output"), sensor_interval int >= 1, progress_interval >= 0
    [mca]          skin (fraction of d, default 0.1), inertia "polygon"|"disc", contacts bool,
                   substeps int 1..16 (MCA sub-cycling), interface_damping 1/s >= 0,
                   interface_band m >= 0 (damping band next to grid interfaces),
                   velocity_noise m/s >= 0, seed int >= 0 (random initial velocities),
                   rebalance 0 | > 1 (re-cut automata strips above this imbalance, 1.25)
    materials, MCA-only keys: fracture "none"|"drucker_prager"|"stress_intensity"|
                   "pair_strain" (+ tensile_strength, compressive_strength,
                   critical_stress_intensity, break_distance), friction, bondable,
                   bond_stress, bond_overlap, bond_slip_velocity, weld_factor, overlap_limit,
                   pair_damping (1/s)
    [checkpoint]   every_steps int >= 0, every_time s >= 0, every_wall s >= 0 (0 = off),
                   keep int >= 1 (default 3), method "auto"|"mpio"|"gather", dir (default
                   "<output dir>/checkpoints")

Modules: :mod:`.errors` (JobError), :mod:`.fields` (typed readers), :mod:`.history`
(time functions), :mod:`.model` (dataclasses), :mod:`.sections` (per-section parsers),
:mod:`.geometry` (tiling checks), :mod:`.loader` (entry points), :mod:`.schema` (the key
tree, from the parsers), :mod:`.sizes` (counts and memory before anything is built,
``check_fits``), :mod:`.compat` (may a job continue from a checkpoint).
"""
from .errors import JobError
from .history import HISTORY_KINDS, History
from .loader import load_job, parse_job
from .model import (BLOCK_KINDS, BOUNDARY_TYPES, GRID_MODELS, PACKINGS, SIDES, Block, Boundary,
                    CheckpointSpec, GridOptions, Job, MCAOptions, Material, OutputSpec, Sensor, TimeSpec)
from .sections import COURANT_LIMIT_GRID, COURANT_LIMIT_MCA, COURANT_LIMIT_SUBSTEPPED

SCHEMA_VERSION = 1
"""Version of the job-file schema this loader implements."""

__all__ = ["load_job", "parse_job", "JobError", "Job", "Material", "Block", "Boundary",
           "History", "Sensor", "TimeSpec", "GridOptions", "OutputSpec", "CheckpointSpec", "MCAOptions",
           "SCHEMA_VERSION",
           "HISTORY_KINDS", "BLOCK_KINDS", "BOUNDARY_TYPES", "PACKINGS", "GRID_MODELS", "SIDES",
           "COURANT_LIMIT_GRID", "COURANT_LIMIT_MCA", "COURANT_LIMIT_SUBSTEPPED"]
