"""What a job costs before it runs: sizes, time step, steps, memory and wall time.

``hpc-mca check`` builds the job exactly as ``run`` does (scenes.assemble, on one process;
a job whose one-process build would not fit in this machine's memory is described from its
counts instead, :func:`_describe_unbuilt`), so a job that ``run`` refuses is refused here
with the same message, and takes the step
size from the same formula (engine.stepper.step_size, sub-steps included). The wall time
comes from a short calibration: a few steps of the job itself on this machine (after the
kernels are compiled), so its per-step overheads are in the figure.
"""
import time

import numpy as np

NOMINAL_STEP_RATE = 1.0e7        # item-steps/s per core, used with --no-calibrate
PARALLEL_EFFICIENCY = 0.85       # assumed for the estimate on several ranks


def _fmt_time(s):
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def _model_bytes(model):
    """Bytes of the arrays the model holds on this rank."""
    total = 0
    a = model.grid.arrays
    for arr in (a.nodes, a.zones, a.fext, a.bc_val, a.bc_flag, a.fcpl, a.fcpl_ext):
        total += arr.nbytes
    if model.mca is not None:
        s = model.mca.sys
        total += sum(v.nbytes for v in s.a.values()) + sum(v.nbytes for v in s.p.values())
        total += s.row_ptr.nbytes + s.col_pair.nbytes + s.col_side.nbytes
    return total


def _describe_unbuilt(job, ranks, one, avail, source):
    """The summary of a job too large to build in one process here (a job meant for many
    ranks): counts and the step bound from the job description alone (config.sizes), the
    nominal rate; nothing is built, so what only building can check is left to ``run``."""
    from hpc_mca.config.sizes import count, format_bytes

    sizes = count(job)
    steps = job.time.steps if job.time.steps is not None else sizes.steps
    per_step = max(sizes.zones + sizes.automata, 1) / NOMINAL_STEP_RATE
    wall = per_step * steps
    lines = [f"job '{job.name}': {job.description}".rstrip(": "),
             f"not built here: one process would need ~{format_bytes(one)}, "
             f"{format_bytes(avail)} is available ({source}); counted from the job "
             "description (run builds and checks it)",
             f"zones {sizes.zones}, automata {sizes.automata}, linked pairs {sizes.pairs}",
             f"time step <= {sizes.dt_max:.4e} s, {steps} steps",
             f"cost ~{per_step * 1e3:.3g} ms per step on 1 core (nominal); wall "
             f"~{_fmt_time(wall)} on 1 core, ~{_fmt_time(wall / ranks / PARALLEL_EFFICIENCY)}"
             f" on {ranks} rank(s) (assuming {PARALLEL_EFFICIENCY:.0%} parallel efficiency)"]
    return "\n".join(lines)


def calibrate(model, seconds=0.3, max_steps=200):
    """Wall seconds per step of the model on this process (after 2 warm-up steps that
    compile or load the kernels); None when the job cannot be stepped (e.g. it is empty)."""
    from hpc_mca.engine.runner import Runner

    runner = Runner(model, out_dir=None, log=lambda *a, **k: None)
    for _ in range(2):
        if runner.finished():
            return None
        runner.advance()
    t0 = time.perf_counter()
    n = 0
    while n < max_steps and time.perf_counter() - t0 < seconds and not runner.finished():
        runner.advance()
        n += 1
    if n == 0:
        return None
    return (time.perf_counter() - t0) / n


def describe_job(job, ranks=1, calibrate_rate=True, available=None):
    """Multi-line summary of a validated job (what ``hpc-mca check`` prints). Raises
    scenes.assemble.AssemblyError for a job that cannot be built. ``available``: (bytes,
    source) of memory instead of config.sizes.available_memory() (a job whose one-process
    build needs more is described from its counts, without building it)."""
    from hpc_mca.engine.stepper import step_size
    from hpc_mca.parallel.comm import SerialWorld
    from hpc_mca.scenes.assemble import assemble, check_ranks

    check_ranks(job, ranks)
    from hpc_mca.config.sizes import available_memory, estimate_memory
    one = estimate_memory(job, 1).per_rank
    avail, source = available_memory() if available is None else available
    if avail is not None and one > avail:
        return _describe_unbuilt(job, ranks, one, avail, source)
    model = assemble(job, SerialWorld())
    x0, x1, y0, y1 = job.bounds
    lines = [f"job '{job.name}': {job.description}".rstrip(": "),
             f"domain x in [{x0:g}, {x1:g}] m, y in [{y0:g}, {y1:g}] m, "
             f"periodic_x = {str(job.periodic_x).lower()}"]
    for m in job.materials:
        lines.append(f"material {m.name}: rho = {m.density:g} kg/m3, E = {m.young:.4g} Pa, "
                     f"nu = {m.poisson:g}, c_p = {m.cp:.1f} m/s, c_s = {m.cs:.1f} m/s")
    zones = 0
    for g in model.grid.geoms:
        nz = g.n_active()
        zones += nz
        lines.append(f"grid part {g.index}: {g.nxz} x {g.ny} zones of h = {g.h:g} m "
                     f"({nz} active){' periodic in x' if g.periodic else ''}")
    automata = model.counts.get("automata", 0)
    if model.mca is not None:
        n_cpl = len(model.coupling) if model.coupling is not None else 0
        lines.append(f"automata: {automata} in {len(job.mca_blocks)} mca block(s)"
                     + (f", {n_cpl} coupled to the grid" if n_cpl else ""))
    sub = job.mca.substeps
    dt = step_size(job.time.courant, model.dt_grid0, model.dt_mca, sub)
    steps = job.time.steps if job.time.steps is not None else int(np.ceil(job.time.end / dt))
    sub_text = f", {sub} automata sub-steps per step" if sub > 1 else ""
    lines.append(f"time step {dt:.4e} s (Courant {job.time.courant:g} x the stable step"
                 f"{sub_text}), {steps} steps, end t = {steps * dt:.4e} s")
    mem = _model_bytes(model)
    lines.append(f"memory ~{mem / 2**20:.1f} MiB of state on 1 rank "
                 f"(~{mem / ranks / 2**20:.1f} MiB per rank on {ranks}, plus ghosts)")
    items = zones + automata
    per_step = calibrate(model) if calibrate_rate else None
    if per_step is not None:
        src = "measured on this machine (a few steps of this job)"
    else:
        per_step = max(items, 1) / NOMINAL_STEP_RATE
        src = "nominal"
    wall = per_step * steps
    rate = f", {zones / per_step:.3e} zone-steps/s" if zones else ""
    if automata:
        rate += f", {automata / per_step:.3e} automaton-steps/s"
    text = (f"cost {per_step * 1e3:.3g} ms per step on 1 core ({src}{rate}); wall "
            f"~{_fmt_time(wall)} on 1 core")
    if ranks > 1:
        text += (f", ~{_fmt_time(wall / ranks / PARALLEL_EFFICIENCY)} on {ranks} rank(s) "
                 f"(assuming {PARALLEL_EFFICIENCY:.0%} parallel efficiency)")
    lines.append(text)
    lines.append(f"sensors: {len(job.sensors)}, every {job.output.sensor_interval} step(s), "
                 f"~{len(job.sensors) * 4 * 8 * steps / job.output.sensor_interval / 2**20:.2f}"
                 f" MiB; output dir '{job.output.dir}'")
    return "\n".join(lines)
