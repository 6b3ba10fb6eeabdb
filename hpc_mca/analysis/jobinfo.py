"""What the analysis reads from a run's job: body heights, wave speeds, sliding, roughness.

The job is parsed and validated by :func:`hpc_mca.config.parse_job` (the one TOML reader of
the project), from its text in ``job.toml`` or in the ``job_text`` attribute of sensors.nc.

    >>> from hpc_mca.analysis.jobinfo import expected_frequencies
    >>> sorted(expected_frequencies(open("jobs/friction.toml").read()))   # doctest: +SKIP
    ['2V/lambda_r', 'V/d', 'V/lambda_r', 'c_p/2H', 'c_p/H', 'c_s/2H', 'c_s/H']
"""
import math

import numpy as np

__all__ = ["as_job", "job_parameters", "expected_frequencies", "plane_strain_speeds",
           "history_function"]


def plane_strain_speeds(density, young, poisson):
    """(c_p, c_s) in m/s: c_p = sqrt(E (1-nu) / (rho (1+nu) (1-2 nu))), c_s = sqrt(E /
    (2 rho (1+nu)))."""
    rho, e, nu = float(density), float(young), float(poisson)
    cp = math.sqrt(e * (1 - nu) / (rho * (1 + nu) * (1 - 2 * nu)))
    cs = math.sqrt(e / (2 * rho * (1 + nu)))
    return cp, cs


def as_job(job):
    """A validated :class:`hpc_mca.config.Job` from a Job, TOML text, a Run, a sensors
    Dataset (its ``job_text``) or an object with ``.text`` / ``.job_text``. Raises
    :class:`hpc_mca.config.JobError` if the text is not a valid job, TypeError if there is
    no job text."""
    from hpc_mca.config import Job, parse_job

    if isinstance(job, Job):
        return job
    text = job
    if not isinstance(text, str):
        for attr in ("job_text", "text"):
            if isinstance(getattr(job, attr, None), str) and getattr(job, attr):
                text = getattr(job, attr)
                break
        else:
            attrs = getattr(job, "attrs", None)
            sensors = getattr(job, "sensors", None)
            if isinstance(attrs, dict) and attrs.get("job_text"):
                text = attrs["job_text"]                 # an xarray Dataset (sensors.nc)
            elif sensors is not None and sensors.attrs.get("job_text"):
                text = sensors.attrs["job_text"]        # a Run without job.toml
    if not isinstance(text, str) or not text:
        raise TypeError("job must be a Job, TOML text, or have .text / .job_text")
    return parse_job(text, source="job_text")


def history_function(h):
    """A callable v(t) (SI) of a job history (a :class:`hpc_mca.config.History` or a
    number)."""
    if h is None:
        return lambda t: 0.0
    if isinstance(h, (int, float)):
        return lambda t: float(h)
    return h


def _final(h):
    """Final (steady) value of a history: constant, ramp, table; 0 for pulses."""
    if h is None:
        return math.nan
    if isinstance(h, (int, float)):
        return float(h)
    if h.kind in ("constant", "ramp"):
        return float(h.param("value"))
    if h.kind == "table":
        return float(h.param("value")[-1])
    return 0.0


def job_parameters(job):
    """What :func:`expected_frequencies` reads from a job: a dict with ``c_p``, ``c_s`` (m/s,
    plane strain) of the lower body's material, ``H`` (lower body height, m), ``H_upper``,
    ``V`` (final top-boundary ``vx``, m/s), ``vx_history`` (a History or None), ``pressure``
    (final top ``ty``, Pa), ``wavelength`` (roughness lambda_r, m), ``contact_y``, ``length``
    (x extent, m), ``d`` (automaton size of the contact block, m) and ``material``; absent
    items are NaN / None.

    The contact surface is the ``contact`` table of an ``mca`` block. The lower body spans
    from the domain's bottom up to the contact's mean height; without a contact it is the
    lowest block.
    """
    job = as_job(job)
    nan = math.nan
    out = {"c_p": nan, "c_s": nan, "H": nan, "H_upper": nan, "V": nan, "vx_history": None,
           "pressure": nan, "wavelength": nan, "contact_y": nan, "length": nan,
           "material": None, "d": nan}
    x0, x1, y0, y1 = job.bounds
    out["length"] = x1 - x0
    block = next((b for b in job.blocks if b.contact is not None), None)
    lowest = min(job.blocks, key=lambda b: b.y0)
    if block is not None:
        c = block.contact
        out.update(contact_y=c.y, H=c.y - y0, H_upper=y1 - c.y, wavelength=c.wavelength,
                   d=block.cell)
    else:
        out["H"] = lowest.height
    mat = job.material(lowest.material)
    out["material"] = mat.name
    out["c_p"], out["c_s"] = mat.cp, mat.cs
    for bnd in job.boundaries:
        if bnd.side != "top":
            continue
        if bnd.vx is not None and out["vx_history"] is None:
            out["vx_history"] = bnd.vx
            out["V"] = _final(bnd.vx)
        if bnd.ty is not None and not math.isfinite(out["pressure"]):
            out["pressure"] = -_final(bnd.ty)
    return out


def expected_frequencies(job):
    """Frequencies (Hz) a contact-spot record should show, ``{label: f}``.

    * ``c_p/2H``, ``c_s/2H``: fundamental thickness resonances (longitudinal, shear) of the
      lower body of height H between the fixed bottom and the contact, plane-strain speeds;
    * ``c_p/H``, ``c_s/H``: their second harmonics (n = 2 of n c / (2H));
    * ``V/lambda_r``, ``2V/lambda_r``: the roughness (asperity passing) frequency of the
      sliding velocity V over the roughness wavelength lambda_r, and its first overtone;
    * ``V/d``: the washboard frequency of one lattice of automata (size d) sliding over
      another; the records show it with its subharmonic V/2d and their multiples, a comb.

    ``job``: anything :func:`as_job` takes. Entries whose inputs are missing from the job
    (no sliding, no contact) are left out.
    """
    p = job_parameters(job)
    out = {}
    h = p["H"]
    if np.isfinite(h) and h > 0 and np.isfinite(p["c_p"]):
        out["c_p/2H"] = p["c_p"] / (2 * h)
        out["c_p/H"] = p["c_p"] / h
        out["c_s/2H"] = p["c_s"] / (2 * h)
        out["c_s/H"] = p["c_s"] / h
    v, lam = p["V"], p["wavelength"]
    if np.isfinite(v) and v != 0 and np.isfinite(lam) and lam > 0:
        out["V/lambda_r"] = abs(v) / lam
        out["2V/lambda_r"] = 2 * abs(v) / lam
    if np.isfinite(v) and v != 0 and np.isfinite(p["d"]) and p["d"] > 0:
        out["V/d"] = abs(v) / p["d"]
    return out
