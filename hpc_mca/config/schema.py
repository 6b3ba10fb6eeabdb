"""The job-file schema as a tree of key names, taken from the section parsers' key lists.

One place that knows every key a job file may hold, for what must enumerate them: the
restart check (:mod:`hpc_mca.config.compat`: is ``--allow-change KEY`` a key at all?) and
the loader's fuzz test. Nothing here is a copy: the names come from
:mod:`hpc_mca.config.sections` and :mod:`hpc_mca.config.history`, and a section added to
``sections.ROOT_KEYS`` without an entry here fails at import.

Generic key paths write an array index as ``[]``: ``materials[].young``,
``boundaries[].ty.amplitude``, ``blocks[].contact.y``.
"""
from __future__ import annotations

import re

from . import sections
from .history import HISTORY_PARAMS

__all__ = ["TABLES", "ARRAYS", "SUBTABLES", "HISTORY_KEYS", "generic_paths", "generic",
           "UNITS"]

TABLES: dict[str, tuple[str, ...]] = {
    "job": sections.JOB_KEYS, "time": sections.TIME_KEYS, "domain": sections.DOMAIN_KEYS,
    "grid": sections.GRID_KEYS, "output": sections.OUTPUT_KEYS,
    "checkpoint": sections.CHECKPOINT_KEYS, "mca": sections.MCA_KEYS,
}
"""``[name]`` sections and their keys."""
ARRAYS: dict[str, tuple[str, ...]] = {
    "materials": sections.MATERIAL_KEYS, "blocks": sections.BLOCK_KEYS,
    "boundaries": sections.BOUNDARY_KEYS, "sensors": sections.SENSOR_KEYS,
    "absorbers": sections.ABSORBER_KEYS,
}
"""``[[name]]`` arrays of tables and the keys of each entry."""
HISTORY_KEYS: tuple[str, ...] = ("type",) + tuple(dict.fromkeys(
    name for params in HISTORY_PARAMS.values() for name in params))
"""Keys of a history table ``{ type = ..., ... }`` (all types together)."""
SUBTABLES: dict[tuple[str, str], tuple[str, ...]] = {
    ("blocks", "contact"): sections.CONTACT_KEYS,
    **{("boundaries", c): HISTORY_KEYS for c in ("vx", "vy", "tx", "ty")},
    **{("absorbers", c): HISTORY_KEYS for c in ("vx", "vy")},
}
"""Inline tables inside array entries (a history may also be a bare number)."""

_missing = set(sections.ROOT_KEYS) - set(TABLES) - set(ARRAYS)
if _missing:                                          # pragma: no cover - a schema change
    raise ImportError(f"hpc_mca.config.schema does not know the section(s) {sorted(_missing)}")

UNITS: dict[str, str] = {
    "cell": "m", "x": "m", "y": "m", "range": "m", "thickness": "m", "wavelength": "m",
    "amplitude": "", "layer": "m", "end": "s", "every_time": "s", "every_wall": "s",
    "snapshot_interval": "s", "density": "kg/m^3", "young": "Pa", "yield_stress": "Pa",
    "hardening": "Pa", "tensile_strength": "Pa", "compressive_strength": "Pa",
    "critical_stress_intensity": "Pa", "bond_stress": "Pa", "break_distance": "m",
    "bond_overlap": "m", "bond_slip_velocity": "m/s", "pair_damping": "1/s",
    "interface_damping": "1/s", "interface_band": "m", "velocity_noise": "m/s",
    "rate": "1/s",
}
"""Unit of a key's value by its last name (for messages); keys not listed have none."""

_INDEX = re.compile(r"\[\d+\]")


def generic(path: str) -> str:
    """``"blocks[1].contact.y"`` -> ``"blocks[].contact.y"``."""
    return _INDEX.sub("[]", path)


def generic_paths() -> tuple[str, ...]:
    """Every generic key path of the schema, sections and array entries included, e.g.
    ``time``, ``time.end``, ``materials``, ``materials[]``, ``materials[].young``,
    ``blocks[].contact``, ``blocks[].contact.y``."""
    out = []
    for name, keys in TABLES.items():
        out.append(name)
        out.extend(f"{name}.{k}" for k in keys)
    for name, keys in ARRAYS.items():
        out += [name, f"{name}[]"]
        for k in keys:
            out.append(f"{name}[].{k}")
            sub = SUBTABLES.get((name, k))
            if sub:
                out.extend(f"{name}[].{k}.{s}" for s in sub)
    return tuple(out)
