"""Entry points: :func:`load_job` (file) and :func:`parse_job` (string)."""
from __future__ import annotations

import os
import tomllib
from pathlib import Path

from . import sections
from .errors import JobError, one_line
from .fields import Table
from .geometry import bounding_box, check_blocks
from .model import Job

__all__ = ["load_job", "parse_job"]


def _build(data: dict, text: str, source: str) -> Job:
    """Validate parsed TOML ``data`` section by section (errors carry no source yet)."""
    root = Table(data, "")
    root.check_keys(sections.ROOT_KEYS)
    name, description = sections.parse_header(root, source)
    periodic_x = sections.parse_domain(root)
    materials = sections.parse_materials(root)
    blocks = sections.parse_blocks(root, materials)
    check_blocks(blocks)
    bounds = bounding_box(blocks)
    time = sections.parse_time(root, has_mca=any(b.kind == "mca" for b in blocks))
    grid = sections.parse_grid(root)
    boundaries = sections.parse_boundaries(root, bounds, periodic_x)
    sensors = sections.parse_sensors(root, bounds)
    output = sections.parse_output(root)
    checkpoint = sections.parse_checkpoint(root)
    mca = sections.parse_mca(root, blocks)
    sections.check_substepped_courant(time, mca, blocks, root)
    absorbers = sections.parse_absorbers(root, bounds, periodic_x)
    return Job(name=name, description=description, source=source, text=text, time=time,
               periodic_x=periodic_x, materials=materials, blocks=blocks, grid=grid,
               boundaries=boundaries, sensors=sensors, output=output, checkpoint=checkpoint,
               mca=mca, absorbers=absorbers)


def parse_job(text: str, source: str = "job.toml") -> Job:
    """Parse and validate a job from TOML ``text``.

    ``source`` names the text in error messages and gives the default job name (its
    stem).  Raises :class:`JobError` with a one-line ``"<source>: <key>: <problem>"``.
    """
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8-sig")
        except UnicodeDecodeError as err:
            raise JobError(f"not valid UTF-8 text ({err.reason} at byte {err.start})",
                           source=source) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise JobError(f"TOML syntax error: {one_line(str(err))}", source=source) from None
    try:
        return _build(data, text, source)
    except JobError as err:
        raise err.with_source(source) from None


def load_job(path: str | os.PathLike) -> Job:
    """Read and validate the job file at ``path``; ``str(path)`` is the message source.

    Raises :class:`JobError` if the file cannot be read, is not UTF-8, or is invalid.
    """
    source = os.fspath(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise JobError("cannot read job file: no such file", source=source) from None
    except IsADirectoryError:
        raise JobError("cannot read job file: is a directory", source=source) from None
    except OSError as err:
        raise JobError(f"cannot read job file: {err.strerror or err}", source=source) from None
    return parse_job(raw, source=source)
