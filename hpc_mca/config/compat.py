"""May this job continue from that checkpoint? The job-compatibility check of a restart.

A checkpoint stores the job text it was written by. A restart compares it with the job it
is given, key by key (:func:`job_differences`), and refuses (:class:`RestartError`, one
line, exit status 2 in the CLI):

* any changed key not covered by an ``--allow-change KEY`` (a key covers itself and
  everything under it: ``materials`` covers ``materials[0].young``);
* a renamed or reordered sensor unless ``sensors`` itself is allowed (its records would go
  on under another name);
* even when allowed, any change that would reinterpret the stored state (:data:`FROZEN`):
  the checkpoint holds zones, nodes, automata and pairs laid out for the blocks' kinds,
  extents, cells, packings, zone models, materials and contact surfaces, masses built from the
  materials' densities, moments of inertia and initial velocities of the automata, the
  periodicity and the sensor file's columns; restored over a job that describes another
  layout they would be silently wrong (or fail later with an array-shape error);
* an ``--allow-change`` that names no key of the job-file schema (with a did-you-mean).

An allowed key that did not change is not an error: it gives a warning the caller prints.
"""
from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field

from . import schema
from .errors import JobError, format_value, one_line

__all__ = ["RestartError", "RestartReview", "flatten", "job_differences", "unknown_allowed",
           "check_allow_change", "review_restart", "check_compatible", "FROZEN"]


class RestartError(RuntimeError):
    """A checkpoint that cannot be used for this job (one-line message)."""


FROZEN: dict[str, str] = {
    "domain.periodic_x": "periodicity of the grid parts and automata",
    "blocks": "number of blocks",
    "blocks[].kind": "grid zones or automata",
    "blocks[].material": "material of the stored zones and automata",
    "blocks[].x": "extent of the stored lattice",
    "blocks[].y": "extent of the stored lattice",
    "blocks[].cell": "lattice spacing of the stored zones or automata",
    "blocks[].packing": "packing of the stored automata",
    "blocks[].model": "zone model of the stored grid state (linear zones keep no area or "
                      "rotation history)",
    "blocks[].contact": "links cut at the contact surface",
    "materials": "number of materials (stored material indices)",
    "materials[].name": "stored material indices",
    "materials[].density": "masses of the stored zones, nodes and automata",
    "mca.inertia": "moments of inertia of the stored automata",
    "mca.velocity_noise": "initial velocities (the checkpoint holds the velocities)",
    "mca.seed": "initial velocities (the checkpoint holds the velocities)",
    "sensors": "number of sensors (columns of sensors.nc)",
}
"""Generic keys whose change would reinterpret the checkpoint's state, and what they fix."""


def flatten(d, prefix=""):
    """{'a': {'b': 1}} -> {'a.b': 1}; arrays of tables get [i] indices."""
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else k))
    elif isinstance(d, list) and d and all(isinstance(v, dict) for v in d):
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix] = d
    return out


def _load(text, what):
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, TypeError) as exc:
        raise RestartError(f"the {what} is not valid TOML ({one_line(exc)})") from None


def job_differences(old_text, new_text):
    """Key paths whose value differs between two job texts (sorted)."""
    a = flatten(_load(old_text, "checkpoint's job text"))
    b = flatten(_load(new_text, "job text"))
    return sorted(k for k in set(a) | set(b) if a.get(k, None) != b.get(k, None))


# ---------------------------------------------------------------------------------------
# --allow-change KEY: is it a key?
# ---------------------------------------------------------------------------------------
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*")


def _suggest(key: str) -> str | None:
    """Closest schema key to ``key`` (indices kept where the user gave them)."""
    paths = schema.generic_paths()
    match = difflib.get_close_matches(schema.generic(key), paths, n=1, cutoff=0.6)
    if not match:
        return None
    indices = iter(re.findall(r"\[(\d+)\]", key))
    return re.sub(r"\[\]", lambda m: f"[{next(indices, '0')}]", match[0])


def unknown_allowed(allowed) -> list[tuple[str, str | None]]:
    """The ``--allow-change`` keys that name no key of the job-file schema, each with its
    closest spelling (or None)."""
    known = set(schema.generic_paths())
    out = []
    for key in allowed:
        ok = isinstance(key, str) and _KEY.fullmatch(key) and schema.generic(key) in known
        if not ok:
            out.append((key, _suggest(key) if isinstance(key, str) else None))
    return out


def _unknown_message(key, hint):
    hint = f" (did you mean '{hint}'?)" if hint else ""
    return (f"--allow-change {key}: not a key of the job file{hint}; give a section or a "
            "key path, e.g. time.end, output, materials[0].young")


def check_allow_change(allowed) -> None:
    """Raise :class:`JobError` (one line) for the first ``--allow-change`` key that is not a
    job key. For the command line, before anything is set up."""
    for key, hint in unknown_allowed(allowed):
        raise JobError(_unknown_message(key, hint))


# ---------------------------------------------------------------------------------------
# the review
# ---------------------------------------------------------------------------------------
@dataclass
class RestartReview:
    """What a restart would change: ``changed`` (sorted key paths), ``frozen`` ([(key, old
    value, new value)]: changes the stored state cannot take), ``refused`` (changed keys no
    ``--allow-change`` covers), ``renamed`` ([(key, old, new)] sensor names), ``warnings``
    (one-line texts for the caller to print)."""

    changed: list
    frozen: list = field(default_factory=list)
    refused: list = field(default_factory=list)
    renamed: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def _covers(allowed_key: str, key: str) -> bool:
    return key == allowed_key or key.startswith(allowed_key + ".") \
        or key.startswith(allowed_key + "[")


def _semantic_frozen(old, new):
    """[(key, old value, new value)] of FROZEN quantities that differ between two parsed
    jobs (defaults filled, so ``packing = "square"`` written out is no change)."""
    out = []

    def cmp(key, a, b):
        if a != b and not (isinstance(a, float) and isinstance(b, float)
                           and math.isnan(a) and math.isnan(b)):
            out.append((key, a, b))

    cmp("domain.periodic_x", old.periodic_x, new.periodic_x)
    if len(new.materials) < len(old.materials):
        out.append(("materials", len(old.materials), len(new.materials)))
    for i, (a, b) in enumerate(zip(old.materials, new.materials)):
        cmp(f"materials[{i}].name", a.name, b.name)
        cmp(f"materials[{i}].density", a.density, b.density)
    if len(old.blocks) != len(new.blocks):
        out.append(("blocks", len(old.blocks), len(new.blocks)))
    for i, (a, b) in enumerate(zip(old.blocks, new.blocks)):
        k = f"blocks[{i}]"
        cmp(f"{k}.kind", a.kind, b.kind)
        cmp(f"{k}.material", a.material, b.material)
        cmp(f"{k}.x", [a.x0, a.x1], [b.x0, b.x1])
        cmp(f"{k}.y", [a.y0, a.y1], [b.y0, b.y1])
        cmp(f"{k}.cell", a.cell, b.cell)
        cmp(f"{k}.packing", a.packing, b.packing)
        cmp(f"{k}.model", a.model, b.model)
        if (a.contact is None) != (b.contact is None):
            out.append((f"{k}.contact", "a contact surface" if a.contact else None,
                        "a contact surface" if b.contact else None))
        elif a.contact is not None:
            for name in ("y", "amplitude", "wavelength", "phase", "material", "layer"):
                cmp(f"{k}.contact.{name}", getattr(a.contact, name), getattr(b.contact, name))
    for name in ("inertia", "velocity_noise", "seed"):
        cmp(f"mca.{name}", getattr(old.mca, name), getattr(new.mca, name))
    if len(old.sensors) != len(new.sensors):
        out.append(("sensors", len(old.sensors), len(new.sensors)))
    return out


def _raw_frozen(changed, a, b):
    """Fallback when the checkpoint's job text no longer parses: FROZEN keys among the raw
    differences (an entry of an array that appears or disappears counts for the array)."""
    out = []
    for key in changed:
        g = schema.generic(key)
        hit = next((f for f in FROZEN if g == f or g.startswith(f + ".")), None)
        if hit is not None and hit not in ("blocks", "materials", "sensors"):
            out.append((key, a.get(key), b.get(key)))
    for arr in ("blocks", "materials", "sensors"):
        n_a = len({m.group(0) for k in a for m in [re.match(rf"{arr}\[\d+\]", k)] if m})
        n_b = len({m.group(0) for k in b for m in [re.match(rf"{arr}\[\d+\]", k)] if m})
        if n_a != n_b and not (arr == "materials" and n_b > n_a):
            out.append((arr, n_a, n_b))
    return out


def review_restart(path, old_text, new_text, allowed) -> RestartReview:
    """Compare the checkpoint's job text with this job's; see the module docstring.
    Raises RestartError only for unreadable job texts; the verdict is in the review."""
    from .loader import parse_job

    allowed = tuple(allowed)
    a = flatten(_load(old_text, "checkpoint's job text"))
    b = flatten(_load(new_text, "job text"))
    changed = sorted(k for k in set(a) | set(b) if a.get(k, None) != b.get(k, None))
    review = RestartReview(changed=changed)
    try:
        old_job = parse_job(old_text, source=str(path))
        new_job = parse_job(new_text, source="job")
    except JobError:
        review.frozen = _raw_frozen(changed, a, b)
    else:
        review.frozen = _semantic_frozen(old_job, new_job)
        names_a = [s.name for s in old_job.sensors]
        names_b = [s.name for s in new_job.sensors]
        if len(names_a) == len(names_b) and "sensors" not in allowed:
            review.renamed = [(f"sensors[{i}].name", x, y)
                              for i, (x, y) in enumerate(zip(names_a, names_b)) if x != y]
    review.refused = [k for k in changed if not any(_covers(al, k) for al in allowed)]
    for al in allowed:
        if not any(_covers(al, k) for k in changed):
            review.warnings.append(f"--allow-change {al}: nothing under {al} changed since "
                                   "the checkpoint")
    return review


_COUNTED = ("blocks", "materials", "sensors")


def _shown(key, value):
    """A value as in a message: with its unit, "(not set)" for an absent key."""
    if value is None:
        return "(not set)"
    unit = schema.UNITS.get(schema.generic(key).rsplit(".", 1)[-1], "")
    return format_value(value) + (f" {unit}" if unit else "")


def _frozen_message(path, key, old, new):
    g = schema.generic(key)
    reason = next(FROZEN[f] for f in sorted(FROZEN, key=len, reverse=True)
                  if g == f or g.startswith(f + "."))
    if key in _COUNTED:
        laid = f"{old} {key}; this job has {new}"
    else:
        laid = f"{key} = {_shown(key, old)}; this job has {_shown(key, new)}"
    return (f"{path}: {key} cannot be changed on restart: the checkpoint's state is laid "
            f"out for {laid} ({reason}; start a new run for this change)")


def _others(keys, first):
    rest = [k for k in keys if k != first]
    if not rest:
        return ""
    shown = ", ".join(rest[:4]) + (", ..." if len(rest) > 4 else "")
    return f"; also changed: {shown}"


def check_compatible(path, old_text, new_text, allowed, warnings=None):
    """Raise RestartError (one line naming the key) unless this job may continue from the
    checkpoint at ``path`` (see the module docstring); returns the changed key paths.

    warnings : a list to which one-line warnings are appended (allowed keys that did not
        change), for the caller to print; None drops them.
    """
    unknown = unknown_allowed(allowed)
    if unknown:
        raise RestartError(_unknown_message(*unknown[0]))
    review = review_restart(path, old_text, new_text, allowed)
    if review.frozen:
        key, old, new = review.frozen[0]
        raise RestartError(_frozen_message(path, key, old, new)
                           + _others([k for k, _, _ in review.frozen], key))
    if review.renamed:
        key, old, new = review.renamed[0]
        raise RestartError(
            f"{path}: sensor '{old}' of the checkpointed job is '{new}' in this job ({key}); "
            f"its records in sensors.nc would go on under another name (restart refused; "
            f"pass --allow-change sensors if that is intended)")
    if review.refused:
        key = review.refused[0]
        a = flatten(tomllib.loads(old_text))
        b = flatten(tomllib.loads(new_text))
        raise RestartError(
            f"{path}: checkpoint was written by a job with {key} = {_shown(key, a.get(key))}; "
            f"this job has {_shown(key, b.get(key))} (restart refused; pass --allow-change "
            f"KEY for each key that may change, e.g. --allow-change {key})"
            + _others(review.refused, key))
    if warnings is not None:
        warnings.extend(review.warnings)
    return review.changed
