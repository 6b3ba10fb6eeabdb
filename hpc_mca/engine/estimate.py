"""What a job costs before it runs: sizes, time step, steps, memory and wall time.

The wall-time estimate uses the grid kernel rate measured on this machine by a short
calibration run (a few hundred thousand zone-steps, after numba compilation).
"""
import time

import numpy as np

from hpc_mca.grid import layout as L

# bytes per zone and per node of the grid state (float64 fields + boundary arrays)
ZONE_BYTES = 8 * L.ZONE_NF
NODE_BYTES = 8 * L.NODE_NF + 8 * 2 + 8 * 2 + 2
NOMINAL_ZONE_RATE = 1.0e7        # zone-steps/s per core, used with --no-calibrate
NOMINAL_AUTOMATON_RATE = 5.0e6   # automaton-steps/s per core, used with --no-calibrate
AUTOMATON_BYTES = 8 * 40 + 2 * 8 * 36   # automaton fields + ~2 pairs of ~36 fields
STEP_OVERHEAD_S = 7e-4           # s per step of the python-level MCA/coupling stages


def measure_zone_rate(n=128, steps=30):
    """Zone-steps per second of one core for the full grid step (numba kernels)."""
    from hpc_mca.grid.kernels import node_update_kernel, zone_update_kernel
    from hpc_mca.grid.part import GridPart, PartGeometry

    mats = np.array([[7800.0, 80.8e9, 175e9, np.inf, 0.0, 6020.0]])
    geom = PartGeometry(0, 0.0, 0.0, 1e-3, n, n, True, np.zeros((n, n), dtype=np.int32))
    part = GridPart(geom, 0, n, mats)
    part.fill_reference_state()
    rng = np.random.default_rng(0)
    part.nodes[..., L.N_VX] = 1e-3 * rng.standard_normal(part.nodes.shape[:2])
    err = np.zeros(5, dtype=np.int64)
    dt = 0.5e-3 / 6020.0

    def one():
        node_update_kernel(part.nodes, part.zones, part.fext, part.bc_flag, part.bc_val,
                           1, 1 + n, dt, dt)
        zone_update_kernel(part.nodes, part.zones, mats, 1e-3, dt, 0.0, 0.0, 0.0, err)

    one()                                 # compile / load from cache
    t0 = time.perf_counter()
    for _ in range(steps):
        one()
    wall = time.perf_counter() - t0
    return n * n * steps / wall


def measure_automaton_rate(n=100, steps=20):
    """Automaton-steps per second of one core for the serial MCA step (square, contacts)."""
    from hpc_mca.mca.materials import Material
    from hpc_mca.mca.packing import make_packing
    from hpc_mca.mca.system import MCASystem

    m = Material.from_E_nu(210e9, 0.3, 7800.0)
    s = MCASystem(m, make_packing("square", n, n, 1e-3, periodic=(True, True)))
    s.a["vx"][:] = 1e-3 * np.random.default_rng(0).standard_normal(s.n)
    dt = s.stable_dt(0.5)
    s.run(2, dt)                          # compile / load from cache
    t0 = time.perf_counter()
    s.run(steps, dt)
    return s.n * steps / (time.perf_counter() - t0)


def _fmt_time(s):
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def describe_job(job, ranks=1, calibrate=True):
    """Multi-line summary of a validated job (what ``hpc-mca check`` prints)."""
    from hpc_mca.scenes.build import grid_parts

    parts = grid_parts(job)
    x0, x1, y0, y1 = job.bounds
    lines = [f"job '{job.name}': {job.description}".rstrip(": "),
             f"domain x in [{x0:g}, {x1:g}] m, y in [{y0:g}, {y1:g}] m, "
             f"periodic_x = {str(job.periodic_x).lower()}"]
    for m in job.materials:
        lines.append(f"material {m.name}: rho = {m.density:g} kg/m3, E = {m.young:.4g} Pa, "
                     f"nu = {m.poisson:g}, c_p = {m.cp:.1f} m/s, c_s = {m.cs:.1f} m/s")
    zones = nodes = 0
    dt_stable = np.inf
    for g in parts:
        nz = int((g.zone_material >= 0).sum())
        zones += nz
        nodes += g.n_node_cols * (g.ny + 1)
        cp_max = max(job.materials[int(i)].cp for i in np.unique(g.zone_material) if i >= 0)
        dt_stable = min(dt_stable, g.h / cp_max)
        lines.append(f"grid part {g.index}: {g.nxz} x {g.ny} zones of h = {g.h:g} m "
                     f"({nz} active){' periodic in x' if g.periodic else ''}")
    automata = 0
    if job.has_mca:
        from hpc_mca.scenes.build import mca_global_system
        system, table = mca_global_system(job, parts)
        automata = system.n
        dt_stable = min(dt_stable, system.stable_dt(1.0))
        lines.append(f"automata: {automata} in {len(job.mca_blocks)} mca block(s)"
                     + (f", {len(table['gid'])} coupled to the grid" if table is not None
                        else ""))
    dt = job.time.courant * dt_stable
    if job.time.steps is not None:
        steps = job.time.steps
    else:
        steps = int(np.ceil(job.time.end / dt))
    mem = zones * ZONE_BYTES + nodes * NODE_BYTES + automata * AUTOMATON_BYTES
    lines.append(f"time step {dt:.4e} s (Courant {job.time.courant:g} x the stable step), "
                 f"{steps} steps, end t = {steps * dt:.4e} s")
    lines.append(f"memory ~{mem / 2**20:.1f} MiB of state ({ZONE_BYTES} B/zone, "
                 f"{NODE_BYTES} B/node, ~{AUTOMATON_BYTES} B/automaton with its pairs)")
    if calibrate:
        rate = measure_zone_rate()
        arate = measure_automaton_rate() if automata else NOMINAL_AUTOMATON_RATE
        src = "measured on this machine"
    else:
        rate = NOMINAL_ZONE_RATE
        arate = NOMINAL_AUTOMATON_RATE
        src = "nominal"
    if automata:
        # express the automata as equivalent zones at the two measured rates, plus the
        # per-step overhead of the MCA stages (python calls, exchanges) of small jobs
        zones_eq = zones + automata * rate / arate + STEP_OVERHEAD_S * rate
        lines.append(f"automaton rate {arate:.3e} automaton-steps/s per core ({src}); "
                     f"per-step overhead ~{STEP_OVERHEAD_S * 1e3:.1f} ms")
        zones = zones_eq
    work = zones * steps
    lines.append(f"cost {work:.3e} zone-steps; kernel rate {rate:.3e} zone-steps/s per core "
                 f"({src}); wall ~{_fmt_time(work / rate)} on 1 core, "
                 f"~{_fmt_time(work / rate / ranks / 0.85)} on {ranks} rank(s) "
                 "(assuming 85 % parallel efficiency)" if ranks > 1 else
                 f"cost {work:.3e} zone-steps; kernel rate {rate:.3e} zone-steps/s per core "
                 f"({src}); wall ~{_fmt_time(work / rate)} on 1 core")
    lines.append(f"sensors: {len(job.sensors)}, every {job.output.sensor_interval} step(s), "
                 f"~{len(job.sensors) * 4 * 8 * steps / job.output.sensor_interval / 2**20:.2f}"
                 f" MiB; output dir '{job.output.dir}'")
    return "\n".join(lines)
