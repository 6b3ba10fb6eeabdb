"""One parser per job-file section.  Each takes the root :class:`Table` (plus what it
depends on) and returns dataclasses, raising a one-line :class:`JobError` at the first
problem.  See :mod:`hpc_mca.config` for the schema.
"""
from __future__ import annotations

import math
from pathlib import PurePath

from .errors import JobError, did_you_mean
from .fields import Table, fmt_num, unknown_key_error
from .geometry import AREA_RTOL, LATTICE_TOL
from .history import parse_history
from .model import (BLOCK_KINDS, BOUNDARY_TYPES, GRID_MODELS, PACKINGS, SIDES, Absorber, Block, Boundary,
                    CheckpointSpec, ContactSurface, GridOptions, MCAOptions, Material, OutputSpec, Sensor, TimeSpec)

__all__ = ["ROOT_KEYS", "parse_header", "parse_domain", "parse_materials", "parse_blocks",
           "parse_time", "parse_grid", "parse_boundaries", "parse_sensors", "parse_output",
           "parse_checkpoint", "parse_mca", "parse_absorbers"]

ROOT_KEYS = ("job", "time", "domain", "materials", "blocks", "grid", "boundaries",
             "sensors", "output", "checkpoint", "mca", "absorbers")
JOB_KEYS = ("name", "description")
TIME_KEYS = ("end", "steps", "courant")
DOMAIN_KEYS = ("periodic_x",)
MATERIAL_KEYS = ("name", "density", "young", "poisson", "yield_stress", "hardening",
                 "fracture", "tensile_strength", "compressive_strength",
                 "critical_stress_intensity", "break_distance", "friction", "bondable",
                 "bond_stress", "bond_overlap", "bond_slip_velocity", "weld_factor",
                 "overlap_limit", "pair_damping")
FRACTURE_KINDS = ("none", "drucker_prager", "stress_intensity", "pair_strain")
MCA_KEYS = ("skin", "inertia", "contacts", "substeps", "interface_damping", "interface_band",
            "velocity_noise", "seed", "rebalance")
BLOCK_KEYS = ("name", "kind", "material", "x", "y", "cell", "packing", "contact", "model")
CONTACT_KEYS = ("y", "amplitude", "wavelength", "phase", "material", "layer")
GRID_KEYS = ("viscosity_quadratic", "viscosity_linear", "hourglass")
BOUNDARY_BASE_KEYS = ("side", "type", "range")
BOUNDARY_COMPONENTS = {"free": (), "fixed": (), "velocity": ("vx", "vy"),
                       "traction": ("tx", "ty")}
BOUNDARY_KEYS = BOUNDARY_BASE_KEYS + ("vx", "vy", "tx", "ty")
SENSOR_KEYS = ("name", "x", "y")
ABSORBER_KEYS = ("side", "thickness", "rate", "vx", "vy")
OUTPUT_KEYS = ("dir", "sensor_interval", "progress_interval", "snapshot_interval",
               "snapshot_times")
CHECKPOINT_KEYS = ("every_steps", "every_time", "every_wall", "keep", "method", "dir")
CHECKPOINT_METHODS = ("auto", "mpio", "gather")

COURANT_LIMIT_GRID = 1.0
"""Courant bound of the explicit Wilkins scheme (dt <= h / c_p)."""
COURANT_LIMIT_MCA = 0.8
"""Courant bound when any block is MCA (rotational / translational stability of automata)."""
SUBSTEP_COURANT_LIMITS = {3: 0.75, 4: 0.75, 5: 0.7, 6: 0.7, 7: 0.55, 8: 0.55}
"""Courant bound of a sub-stepped grid/automata joint by ``[mca] substeps`` = N >= 3 (N = 2 and
1 keep COURANT_LIMIT_MCA). The grid's single impulse per N automata steps resonates with the
automata's fastest modes; from white noise (tools/stability_map.py, d = h/N, 2000 steps) the
joint is stable / grows at: N = 2 0.95 / 1.1, N = 3 0.77 / 0.8, N = 4 0.75 / 0.8, N = 5 0.75 /
-, N = 6 0.7 / 0.75, N = 8 0.55 / 0.6 (N = 5 and 7 take the bound of the next N measured)."""
COURANT_LIMIT_SUBSTEPPED = SUBSTEP_COURANT_LIMITS[3]
"""The bound for N = 3, the largest sub-stepped one."""
MAX_SUBSTEPS_AT_JOINT = max(SUBSTEP_COURANT_LIMITS)
"""Largest ``[mca] substeps`` measured stable at a grid/automata joint (the bound falls with N)."""


def _unique(name: str, seen: dict[str, int], section: str, t: Table) -> None:
    if name in seen:
        raise JobError(f"duplicate name; already used by {section}[{seen[name]}]",
                       key=t.key("name"), value=name)
    seen[name] = len(seen)


def parse_header(root: Table, source: str) -> tuple[str, str]:
    """``[job]`` -> (name, description).  name defaults to the stem of ``source``."""
    default = PurePath(source).stem or "job"
    t = root.subtable("job")
    if t is None:
        return default, ""
    t.check_keys(JOB_KEYS)
    return t.string("name", default), t.string("description", "", nonempty=False)


def parse_domain(root: Table) -> bool:
    """``[domain]`` -> periodic_x."""
    t = root.subtable("domain")
    if t is None:
        return False
    t.check_keys(DOMAIN_KEYS)
    return t.boolean("periodic_x", False)


def parse_materials(root: Table) -> tuple[Material, ...]:
    """``[[materials]]`` (at least one, unique names)."""
    out, seen = [], {}
    for t in root.tables("materials", required=True):
        t.check_keys(MATERIAL_KEYS)
        name = t.string("name")
        _unique(name, seen, "materials", t)
        out.append(Material(
            name=name,
            density=t.number("density", gt=0),
            young=t.number("young", gt=0),
            poisson=t.number("poisson", gt=-1, lt=0.5),
            yield_stress=t.number("yield_stress", math.inf, allow_inf=True, gt=0),
            hardening=t.number("hardening", 0.0, ge=0),
            **_automaton_material(t),
        ))
        _check_wave_speeds(out[-1], t)
    return tuple(out)


def _check_wave_speeds(m: Material, t: Table) -> None:
    """Moduli and wave speeds must come out finite and positive (a density of 1e-320 or a
    modulus of 1e308 pass their own range checks and give c_p = inf, then dt = 0)."""
    derived = (m.bulk_modulus, m.shear_modulus, m.p_modulus, m.cp, m.cs)
    if all(math.isfinite(v) and v > 0 for v in derived):
        return
    raise JobError(f"density = {fmt_num(m.density)} kg/m^3, young = {fmt_num(m.young)} Pa and "
                   f"poisson = {fmt_num(m.poisson)} give a wave speed c_p = {m.cp:g} m/s; "
                   "the moduli and c_p must be finite numbers", key=t.key("name"), value=m.name)


def _automaton_material(t: Table) -> dict:
    """The MCA-only keys of a material (fracture, contact friction, bonding)."""
    inf = math.inf
    kw = dict(
        fracture=t.string("fracture", "none", choices=FRACTURE_KINDS),
        tensile_strength=t.number("tensile_strength", inf, allow_inf=True, gt=0),
        compressive_strength=t.number("compressive_strength", inf, allow_inf=True, gt=0),
        critical_stress_intensity=t.number("critical_stress_intensity", inf, allow_inf=True,
                                           gt=0),
        break_distance=t.number("break_distance", inf, allow_inf=True, gt=0),
        friction=t.number("friction", 0.3, ge=0),
        bondable=t.boolean("bondable", False),
        bond_stress=t.number("bond_stress", inf, allow_inf=True, gt=0),
        bond_overlap=t.number("bond_overlap", inf, allow_inf=True, gt=0),
        bond_slip_velocity=t.number("bond_slip_velocity", inf, allow_inf=True, gt=0),
        weld_factor=t.number("weld_factor", 1.0, gt=0, le=1),
        overlap_limit=t.number("overlap_limit", 0.5, gt=0, lt=1),
        pair_damping=t.number("pair_damping", 0.0, ge=0),
    )
    need = {"drucker_prager": ("tensile_strength", "compressive_strength"),
            "stress_intensity": ("critical_stress_intensity",),
            "pair_strain": ("break_distance",)}.get(kw["fracture"], ())
    for key in need:
        if key not in t.data:
            raise JobError(f"required by fracture = '{kw['fracture']}'", key=t.key(key))
    return kw


def _whole_cells(t: Table, axis: str, lo: float, hi: float, cell: float) -> None:
    """The extent is a whole number of cells, to LATTICE_TOL of a cell (or the rounding of
    the division where the count is so large that it exceeds that)."""
    n = (hi - lo) / cell
    if not math.isfinite(n):
        raise JobError(f"({axis}1 - {axis}0)/cell is not a finite number: the cell is too "
                       f"small for the extent {axis} = [{fmt_num(lo)}, {fmt_num(hi)}]",
                       key=t.key("cell"), value=t.data["cell"])
    r = round(n)
    if r < 1 or abs(n - r) > max(LATTICE_TOL, 4.0 * n * 2.0**-52):
        shown = f"{n:.6g}"
        if float(shown) == r:                         # "1e+06" for 1000000.5 would look whole
            shown = repr(n)
        raise JobError(f"({axis}1 - {axis}0)/cell = {shown} must be a whole number of cells "
                       f"({axis} = [{fmt_num(lo)}, {fmt_num(hi)}])", key=t.key("cell"),
                       value=t.data["cell"])


def parse_blocks(root: Table, materials: tuple[Material, ...]) -> tuple[Block, ...]:
    """``[[blocks]]`` (at least one), each checked on its own; see
    :func:`hpc_mca.config.geometry.check_blocks` for the checks between blocks."""
    names = [m.name for m in materials]
    out, seen = [], {}
    for i, t in enumerate(root.tables("blocks", required=True)):
        t.check_keys(BLOCK_KEYS)
        name = t.string("name", f"block{i}")
        _unique(name, seen, "blocks", t)
        kind = t.string("kind", choices=BLOCK_KINDS)
        material = t.string("material")
        if material not in names:
            hint = did_you_mean(material, names)
            raise JobError("no such material; defined: " + ", ".join(names)
                           + (f" (did you mean '{hint}'?)" if hint else ""),
                           key=t.key("material"), value=material)
        x0, x1 = t.pair("x", "x0", "x1")
        y0, y1 = t.pair("y", "y0", "y1")
        cell = t.number("cell", gt=0)
        _whole_cells(t, "x", x0, x1, cell)
        _whole_cells(t, "y", y0, y1, cell)
        if kind == "grid":
            if t.has("packing"):
                raise JobError("only allowed for kind 'mca' (grid blocks have no packing)",
                               key=t.key("packing"), value=t.data["packing"])
            packing = None
            model = t.string("model", "lagrangian", choices=GRID_MODELS)
        else:
            if t.has("model"):
                raise JobError("only allowed for kind 'grid' (the zone model of a grid "
                               "block; automata have none)", key=t.key("model"),
                               value=t.data["model"])
            packing = t.string("packing", "square", choices=PACKINGS)
            model = None
        contact = None
        if t.has("contact"):
            if kind != "mca":
                raise JobError("only allowed for kind 'mca' (a contact surface between "
                               "automata)", key=t.key("contact"))
            contact = _parse_contact(t.subtable("contact"), names, y0, y1)
        out.append(Block(name, kind, material, x0, x1, y0, y1, cell, packing, contact, model))
    return tuple(out)


def _parse_contact(c: Table, names, y0: float, y1: float) -> ContactSurface:
    """The ``contact`` table of an mca block (a rough contact surface)."""
    c.check_keys(CONTACT_KEYS)
    y = c.number("y")
    amp = c.number("amplitude", 0.0, ge=0)
    if not (y0 < y - amp and y + amp < y1):
        raise JobError(f"the surface y +- amplitude must lie inside the block "
                       f"(y in ({fmt_num(y0)}, {fmt_num(y1)}))", key=c.key("y"), value=y)
    mat = c.string("material")
    if mat not in names:
        raise JobError("no such material; defined: " + ", ".join(names),
                       key=c.key("material"), value=mat)
    return ContactSurface(y=y, amplitude=amp, wavelength=c.number("wavelength", gt=0),
                          phase=c.number("phase", 0.0), material=mat,
                          layer=c.number("layer", 0.0, ge=0))


def parse_time(root: Table, has_mca: bool) -> TimeSpec:
    """``[time]`` (required): exactly one of end / steps, and courant."""
    t = root.subtable("time", required=True)
    t.check_keys(TIME_KEYS)
    if t.has("end") and t.has("steps"):
        raise JobError("give exactly one of 'end' (s) and 'steps', not both", key="time")
    if not t.has("end") and not t.has("steps"):
        raise JobError("exactly one of 'end' (s) and 'steps' is required; got neither",
                       key="time")
    end = t.number("end", None, gt=0)
    steps = t.integer("steps", None, gt=0)
    if has_mca:
        limit, why = COURANT_LIMIT_MCA, ("limit 0.8 because a block is 'mca': MCA "
                                         "rotational/translational stability limit")
    else:
        limit, why = COURANT_LIMIT_GRID, "explicit grid scheme is unstable above dt = h/c_p"
    courant = t.number("courant", gt=0, le=limit, why=why)
    return TimeSpec(end=end, steps=steps, courant=courant)


def _grid_meets_mca(blocks) -> bool:
    """True if some mca block shares a stretch of an edge with a grid block."""
    for m in blocks:
        for g in blocks:
            if m.kind != "mca" or g.kind != "grid":
                continue
            tol = 1e-9 * min(m.cell, g.cell)
            x_overlap = min(m.x1, g.x1) - max(m.x0, g.x0) > tol
            y_overlap = min(m.y1, g.y1) - max(m.y0, g.y0) > tol
            if x_overlap and (abs(m.y0 - g.y1) < tol or abs(m.y1 - g.y0) < tol):
                return True
            if y_overlap and (abs(m.x0 - g.x1) < tol or abs(m.x1 - g.x0) < tol):
                return True
    return False


def parse_mca(root: Table, blocks=()) -> MCAOptions:
    """``[mca]`` (optional): numerics of the automata."""
    t = root.subtable("mca")
    if t is None:
        return MCAOptions()
    t.check_keys(MCA_KEYS)
    if t.number("interface_damping", 0.0, ge=0) > 0 and not _grid_meets_mca(blocks):
        raise JobError("allowed only where an mca block meets a grid block (no grid-"
                       "automata interface in this job); use 0",
                       key=t.key("interface_damping"), value=t.data["interface_damping"])
    return MCAOptions(skin=t.number("skin", 0.1, gt=0, le=1),
                      inertia=t.string("inertia", "polygon", choices=("polygon", "disc")),
                      contacts=t.boolean("contacts", True),
                      substeps=t.integer("substeps", 1, ge=1, le=16),
                      interface_damping=t.number("interface_damping", 0.0, ge=0),
                      interface_band=t.number("interface_band", 0.0, ge=0),
                      velocity_noise=t.number("velocity_noise", 0.0, ge=0),
                      seed=t.integer("seed", 0, ge=0),
                      rebalance=_rebalance(t))


def _rebalance(t: Table) -> float:
    """``[mca] rebalance``: 0 (never re-cut) or an imbalance threshold > 1."""
    value = t.number("rebalance", 1.25, ge=0)
    if 0.0 < value <= 1.0:
        raise JobError("must be 0 (never re-cut the automata strips) or > 1 (the estimated "
                       "largest/mean cost per rank that triggers a re-cut)",
                       key=t.key("rebalance"), value=t.data["rebalance"])
    return value


def check_substepped_courant(time: TimeSpec, mca: MCAOptions, blocks, root: Table) -> None:
    """A sub-stepped joint (``[mca] substeps`` = N >= 3 where an mca block meets a grid block)
    is stable only up to ``time.courant`` = SUBSTEP_COURANT_LIMITS[N], and only N <=
    MAX_SUBSTEPS_AT_JOINT is measured."""
    n = mca.substeps
    if n < 3 or not _grid_meets_mca(blocks):
        return
    if n > MAX_SUBSTEPS_AT_JOINT:
        raise JobError(f"must be <= {MAX_SUBSTEPS_AT_JOINT} where an mca block meets a grid "
                       "block: the stable Courant factor of the sub-stepped joint falls with "
                       f"the sub-steps and is measured up to {MAX_SUBSTEPS_AT_JOINT} "
                       "(docs/theory.md#sub-cycling)", key="mca.substeps", value=n)
    limit = SUBSTEP_COURANT_LIMITS[n]
    if time.courant <= limit:
        return
    raise JobError(f"must be in (0, {limit:g}] with [mca] substeps = {n}: the sub-stepped "
                   "grid/automata joint is unstable above it (docs/theory.md#sub-cycling); "
                   "lower time.courant or use fewer substeps",
                   key="time.courant", value=root.subtable("time").data["courant"])


def parse_grid(root: Table) -> GridOptions:
    """``[grid]`` (optional): artificial viscosity and hourglass control."""
    t = root.subtable("grid")
    if t is None:
        return GridOptions()
    t.check_keys(GRID_KEYS)
    return GridOptions(viscosity_quadratic=t.number("viscosity_quadratic", 0.0, ge=0),
                       viscosity_linear=t.number("viscosity_linear", 0.0, ge=0),
                       hourglass=t.number("hourglass", 0.0, ge=0, le=0.5))


def _boundary_keys(t: Table) -> tuple[str, ...]:
    kind = t.data.get("type")
    if isinstance(kind, str) and kind in BOUNDARY_COMPONENTS:
        return BOUNDARY_BASE_KEYS + BOUNDARY_COMPONENTS[kind]
    return BOUNDARY_KEYS


def _claims(bc: Boundary) -> set[str]:
    """Velocity components ('x', 'y') a boundary condition prescribes (free/fixed: both)."""
    if bc.type in ("free", "fixed"):
        return {"x", "y"}
    return {c[1] for c in ("vx", "vy", "tx", "ty") if getattr(bc, c) is not None}


def parse_boundaries(root: Table, bounds: tuple[float, float, float, float],
                     periodic_x: bool) -> tuple[Boundary, ...]:
    """``[[boundaries]]`` (optional).  Segments default to the whole side; two entries on
    the same side may overlap only if they prescribe different components."""
    X0, X1, Y0, Y1 = bounds
    out: list[Boundary] = []
    for i, t in enumerate(root.tables("boundaries")):
        allowed = _boundary_keys(t)
        for key in t.data:
            if key not in BOUNDARY_KEYS:
                raise unknown_key_error(t.path, key, allowed)
        side = t.string("side", choices=SIDES)
        if periodic_x and side in ("left", "right"):
            raise JobError("not allowed when domain.periodic_x = true (left and right are "
                           "joined periodically); allowed sides: 'bottom', 'top'",
                           key=t.key("side"), value=side)
        kind = t.string("type", choices=BOUNDARY_TYPES)
        for key in t.data:
            if key not in allowed:
                comps = ", ".join(BOUNDARY_COMPONENTS[kind]) or "no components"
                raise JobError(f"not allowed for type '{kind}' (it takes {comps}); allowed: "
                               + ", ".join(allowed), key=t.key(key))
        axis, lo, hi = ("y", Y0, Y1) if side in ("left", "right") else ("x", X0, X1)
        if t.has("range"):
            a, b = t.pair("range", "a", "b")
            tol = AREA_RTOL * (hi - lo)
            if a < lo - tol or b > hi + tol:
                raise JobError(f"must lie within the {side} side, {axis} in "
                               f"[{fmt_num(lo)}, {fmt_num(hi)}]", key=t.key("range"),
                               value=t.data["range"])
            a, b = max(a, lo), min(b, hi)
        else:
            a, b = lo, hi
        comps = {c: parse_history(t.data[c], t.key(c))
                 for c in BOUNDARY_COMPONENTS[kind] if c in t.data}
        if BOUNDARY_COMPONENTS[kind] and not comps:
            c1, c2 = BOUNDARY_COMPONENTS[kind]
            unit = "m/s" if kind == "velocity" else "Pa"
            raise JobError(f"type '{kind}' needs {c1} and/or {c2} ({unit})", key=t.path)
        bc = Boundary(side=side, type=kind, a=a, b=b, **comps)
        for j, other in enumerate(out):
            if other.side != side:
                continue
            tol = AREA_RTOL * (hi - lo)
            s0, s1 = max(a, other.a), min(b, other.b)
            common = _claims(bc) & _claims(other)
            if s1 - s0 > tol and common:
                raise JobError(
                    f"overlaps boundaries[{j}] on side '{side}' ({axis} in [{fmt_num(s0)}, "
                    f"{fmt_num(s1)}]) and both set the {'/'.join(sorted(common))} "
                    "component; each part of a side takes one condition per component",
                    key=t.path)
        out.append(bc)
    return tuple(out)


def parse_sensors(root: Table, bounds: tuple[float, float, float, float]) -> tuple[Sensor, ...]:
    """``[[sensors]]`` (optional): named points inside the closed domain rectangle."""
    X0, X1, Y0, Y1 = bounds
    out, seen = [], {}
    for t in root.tables("sensors"):
        t.check_keys(SENSOR_KEYS)
        name = t.string("name")
        _unique(name, seen, "sensors", t)
        x, y = t.number("x"), t.number("y")
        for axis, v, lo, hi in (("x", x, X0, X1), ("y", y, Y0, Y1)):
            tol = AREA_RTOL * (hi - lo)
            if not lo - tol <= v <= hi + tol:
                raise JobError(f"sensor '{name}' lies outside the domain; {axis} must be in "
                               f"[{fmt_num(lo)}, {fmt_num(hi)}]", key=t.key(axis),
                               value=t.data[axis])
        out.append(Sensor(name, min(max(x, X0), X1), min(max(y, Y0), Y1)))
    return tuple(out)


def parse_absorbers(root: Table, bounds: tuple[float, float, float, float],
                    periodic_x: bool) -> tuple[Absorber, ...]:
    """``[[absorbers]]`` (optional): damping layers, at most one per side."""
    X0, X1, Y0, Y1 = bounds
    out, seen = [], {}
    for i, t in enumerate(root.tables("absorbers")):
        t.check_keys(ABSORBER_KEYS)
        side = t.string("side", choices=SIDES)
        if side in seen:
            raise JobError(f"a second absorber on side '{side}' (absorbers[{seen[side]}] "
                           "has it already)", key=t.key("side"), value=side)
        seen[side] = i
        if periodic_x and side in ("left", "right"):
            raise JobError("no absorber on a periodic side; use 'bottom' or 'top'",
                           key=t.key("side"), value=side)
        extent = (Y1 - Y0) if side in ("bottom", "top") else (X1 - X0)
        thickness = t.number("thickness", gt=0.0, le=extent,
                             why=f"the domain is {fmt_num(extent)} m across")
        ref = {c: parse_history(t.data[c], t.key(c)) for c in ("vx", "vy") if c in t.data}
        out.append(Absorber(side, thickness, t.number("rate", gt=0.0), **ref))
    return tuple(out)


def parse_output(root: Table) -> OutputSpec:
    """``[output]`` (optional)."""
    t = root.subtable("output")
    if t is None:
        return OutputSpec()
    t.check_keys(OUTPUT_KEYS)
    return OutputSpec(dir=t.string("dir", "output"),
                      sensor_interval=t.integer("sensor_interval", 1, ge=1),
                      progress_interval=t.integer("progress_interval", 0, ge=0),
                      snapshot_interval=t.number("snapshot_interval", 0.0, ge=0),
                      snapshot_times=tuple(sorted(t.number_list("snapshot_times", (),
                                                                 ge=0.0))))



def parse_checkpoint(root: Table) -> CheckpointSpec:
    """``[checkpoint]`` (optional)."""
    t = root.subtable("checkpoint")
    if t is None:
        return CheckpointSpec()
    t.check_keys(CHECKPOINT_KEYS)
    return CheckpointSpec(every_steps=t.integer("every_steps", 0, ge=0),
                          every_time=t.number("every_time", 0.0, ge=0),
                          every_wall=t.number("every_wall", 0.0, ge=0),
                          keep=t.integer("keep", 3, ge=1),
                          method=t.string("method", "auto", choices=CHECKPOINT_METHODS),
                          dir=t.string("dir", "", nonempty=False))
