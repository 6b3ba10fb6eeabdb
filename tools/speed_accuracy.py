#!/usr/bin/env python
"""Speed versus accuracy on Lamb's problem: Wilkins grid, MCA (square, hex_x), the coupled
grid/MCA hybrid, and devito's staggered-grid velocity-stress solver.

    python tools/speed_accuracy.py                 # >= 4 resolutions per method (~10-15 min)
    python tools/speed_accuracy.py --quick         # 3 resolutions, grid + hybrid (~2 min)
    python tools/speed_accuracy.py --methods grid,hybrid --levels 13,26,52 --out DIR

The problem (docs/theory.md#lamb-problem): a vertical Ricker line load (f0 = 125 kHz, delay 1.5/f0,
-1e8 Pa over [-h, h], the 1/4-1/2-1/4 split over three surface points) on a steel
half-plane (E = 210 GPa, nu = 0.3, rho = 7800 kg/m^3; lambda_S = c_s/f0 = 25.7 mm), surface
receivers at x = +-5 cm and +-10 cm (1.94 and 3.89 lambda_S). The domain is sized per
resolution so that no echo of the domain's sides or bottom reaches a receiver before the end
of its record (:func:`record_end`); every method gets the same domain and records.

Error measures, against the analytic Cagniard-de Hoop solution of
:mod:`hpc_mca.analysis.lamb` for the same three-point load (superposition):

* ``l2``: whole-record relative L2 misfit of the surface vertical velocity v_y, summed over
  the receivers, each record from t = 0 to :func:`record_end` (Rayleigh arrival + 1.6/f0):
  ``sqrt(sum (v - v_a)^2 / sum v_a^2)``;
* ``l2_pre``: the same before the Rayleigh pulse, window [0, t_R - 0.75/f0] (cosine taper
  over its last 0.25/f0): P, the head (conical) wave and the S arrival region, not the
  dispersive Rayleigh pulse that dominates ``l2`` (docs/theory.md#lamb-problem);
* ``dt_rayleigh``: Rayleigh arrival-time error at the far receiver (10 cm), the lag of the
  cross-correlation peak of v_y with the analytic v_y in a tapered window +-1/f0 around the
  theoretical arrival, relative to the travel time x/c_R (negative = early);
* ``dt_p``: the same for the P arrival (window +-0.8/f0);
* ``l2_vx``: the whole-record L2 of the surface horizontal velocity v_x, as ``l2``
  (devito records only v_z at the surface - its v_x lives half a cell below - so its rows
  have none).

hpc_mca's sensor velocities are leapfrog half-step values stamped with the end of the step;
they are compared at their own time, (t^n + t^{n+1})/2 (:func:`velocity_times`).

Costs: wall time of the run (2 MPI ranks for hpc_mca, 2 OpenMP threads for devito; this
machine's 2 cores are shared, timings are noisy), and the work ``zones x steps`` +
``automata x steps`` (devito: grid points x steps).

Every method's job is built by :func:`lamb_job`; tests/test_lamb_hybrid.py uses it too.
Output: ``OUT/speed_accuracy.csv`` and ``OUT/speed_accuracy.png`` (top row: error against
zones per lambda_S; bottom row: against wall time; log axes). The chart-only method
``mca_hex_plain`` (hex_x before its close-packed face rows got the area 5/4 d/sqrt 3) comes
from CSV rows of an earlier version (``--replot``); this version cannot run it.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

E, NU, RHO = 210e9, 0.3, 7800.0
G = E / (2 * (1 + NU))
K = E / (3 * (1 - 2 * NU))
CP = math.sqrt((K + 4 * G / 3) / RHO)
CS = math.sqrt(G / RHO)
F0 = 1.25e5                      # Hz, Ricker peak frequency
DELAY = 1.5 / F0                 # s (1.2e-5 as jobs/lamb_grid.toml)
LOAD = 1.0e8                     # Pa over [-h, h] (pushing into the medium)
LAMBDA_S = CS / F0               # m, dominant S wavelength (25.74 mm)
RECEIVERS = (0.05, 0.10)         # m, surface receivers, both sides of the source
COURANT = 0.5


def rayleigh_speed():
    from hpc_mca.analysis.lamb import rayleigh_speed as cr
    return cr(CP, CS)


CR = rayleigh_speed()


# ------------------------------------------------------------------------------------------
# geometry
# ------------------------------------------------------------------------------------------
def record_end(x):
    """End (s) of the record used at offset |x| from the source: Rayleigh arrival + 1.6/f0."""
    return DELAY + abs(x) / CR + 1.6 / F0


def domain_size(receivers=RECEIVERS, h=1e-3):
    """(half width, depth) in m, multiples of 2h, such that no P echo of a side or of the
    bottom reaches a receiver before :func:`record_end` (the source starts at t ~ 0):
    (2 X - x) / c_p > t_end and sqrt(x^2 + 4 Y^2) / c_p > t_end for every receiver x."""
    X = Y = 0.0
    for x in receivers:
        L = CP * record_end(x)
        X = max(X, 0.5 * (L + x))
        Y = max(Y, 0.5 * math.sqrt(max(L * L - x * x, 0.0)))
    q = 2 * h
    return q * math.ceil(X * 1.01 / q), q * math.ceil(Y * 1.01 / q)


def mca_courant_ratio():
    """dt_MCA / dt_grid for square automata of size d = h (J = m d^2/6): the rotational
    limit d/(sqrt(6) c_s) against the grid's h/c_p (docs/theory.md#automata-stable-time-step, #grid-stable-time-step)."""
    return min(1.0, CP / (math.sqrt(6.0) * CS))


def _fmt(v):
    return repr(float(v))


def _ricker(amp):
    return (f'{{ type = "ricker", amplitude = {_fmt(amp)}, frequency = {_fmt(F0)}, '
            f'delay = {_fmt(DELAY)} }}')


def _top_traction(a, b, amp):
    return (f'[[boundaries]]\nside = "top"\ntype = "traction"\n'
            f'range = [{_fmt(a)}, {_fmt(b)}]\nty = {_ricker(amp)}\n\n')


_BUG_CACHE = {}


def traction_bug_present():
    """Whether a top traction next to a coupled mca block is mis-distributed (see
    tests/test_lamb_hybrid.py::test_top_traction_split_across_interface): with grid x < 0
    and coupled MCA x > 0, the first free automaton of the top row (x = d) gets the
    tributary length [x_lo, 1.5 d] (the *domain's* left end instead of 0.5 d), and the
    interface node only its grid-side half [-h/2, 0]. Probed on a tiny scene (no run)."""
    if "bug" in _BUG_CACHE:
        return _BUG_CACHE["bug"]
    lengths = load_lengths(lamb_job("hybrid", 1e-3, half_width=0.01, depth=0.004,
                                    receivers=(), compensate=False, end=1e-6))
    _BUG_CACHE["bug"] = not np.isclose(lengths.get(0.001, 0.0), 0.0005, rtol=1e-6)
    return _BUG_CACHE["bug"]


def load_lengths(text):
    """{x: traction length (m) x amplitude factor} of the top ty tractions as the solver
    set up for ``text`` distributes them (summed over the grid nodes and free automata at
    x; the factor is the history's amplitude over -LOAD). Builds the scene, no step."""
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.parallel.comm import SerialWorld

    job = parse_job(text, source="probe.toml")
    sim = Simulation(job, SerialWorld(), out_dir=None, log=lambda *a: None)
    out = {}

    def add(x, v):
        k = round(float(x), 9)
        out[k] = out.get(k, 0.0) + v

    _, _, trac_tab, trac_hist, trac_len, _, _ = sim.grid.bc
    histories = sim.m.histories
    for (p, li, _, comp), hid, ln in zip(trac_tab, trac_hist, trac_len):
        if comp == 1:
            part = sim.grid.parts[int(p)]
            col = part.local_to_global_col(int(li))
            add(part.geom.x0 + col * part.geom.h, ln * _amp_factor(histories.item(int(hid))))
    if sim.mca is not None:
        a = sim.mca.sys.a
        for gids, comp, hid, length in sim.mca.bc.trac_table:
            if comp != 1:
                continue
            for gid, ln in zip(gids, length):
                k = sim.mca.local_index(int(gid))
                add(a["x"][k], ln * _amp_factor(histories.item(int(hid))))
    if hasattr(sim, "close"):
        sim.close()
    return out


def _amp_factor(hist):
    """Amplitude of a Ricker history relative to -LOAD (1 for the nominal load)."""
    v = hist(DELAY) if callable(hist) else float(hist)
    return v / -LOAD


def lamb_job(method, h, *, src_x=0.0, interface_x=0.0, receivers=RECEIVERS, name=None,
             half_width=None, depth=None, end=None, ray_radii=(), snapshot_times=(),
             compensate="auto", courant=None, reference_lattice=False, header="",
             description=None, out_dir=None, head_sensors=(), model=None):
    """TOML text of the Lamb job for one method at zone / automaton size ``h`` (m).

    method : "grid" | "mca" (square) | "mca_hex" (hex_x) | "hybrid" (grid for
        x < interface_x, coupled square MCA with d = h for x > interface_x).
    src_x : load centre (m); the load covers [src_x - h, src_x + h] (1/4-1/2-1/4 over
        three surface points). The domain is centred on the source.
    receivers : offsets from the source (m); a surface sensor at src_x - x and src_x + x
        each (names "L<mm>", "R<mm>"), on the top row of automata for the pure MCA
        (their centres lie d/2 (square) below the free surface).
    half_width, depth : domain half width about the source and depth (default
        :func:`domain_size`); end : record end (default :func:`record_end` of the
        farthest receiver).
    ray_radii : distances (m) of sensors on the two 45-degree rays below the source
        (names "rayL80", "rayR80", ... in mm), for the P and S arrivals at depth.
    head_sensors : (x, depth) pairs (m): sensors at src_x -+ x, y = -depth (names
        "headL120", ... in mm of x) where the head (conical) wave is separated from P and
        S (x beyond the critical distance depth tan(theta_c) and well beyond depth).
    header : comment lines put before the job; description, out_dir : job.description,
        output.dir.
    compensate : for the hybrid, add the traction segments that undo the
        mis-distribution found by :func:`traction_bug_present` ("auto": only if present;
        False: the plain load). Nothing is added where the load cannot reach the
        mis-distributed automaton.
    courant : time.courant (default 0.5).
    model : zone model of the grid blocks (``blocks[].model``): None (the default,
        Wilkins zones) or "linear" (hpc_mca.grid.linear).
    reference_lattice : the pure-method references of the hybrid. "mca": the hybrid's
        node-centred lattice (automata on the node lines, half automata on the faces, the
        free surface on their centres) by coupling a 2-zone grid strip at the far right
        edge; "grid": a 2-automata coupled MCA strip at the far right edge, so that the
        step is the hybrid's (MCA-limited, fixed; a pure grid's step follows the
        deformation) and the grid part computes bitwise what the hybrid's does until a
        signal from the interface arrives.
    """
    if half_width is None or depth is None:
        X, Y = domain_size(receivers or RECEIVERS, h)
        half_width = X if half_width is None else half_width
        depth = Y if depth is None else depth
    if end is None:
        end = record_end(max(receivers)) if receivers else 1e-6
    xl, xr = src_x - half_width, src_x + half_width
    name = name or f"lamb_{method}_h{h * 1e3:g}mm"
    if courant is None:
        courant = COURANT
    description = description or (f"Lamb problem, {method}, h = {h:g} m, source at "
                                  f"x = {src_x:g} m")
    head = (header + f'[job]\nname = "{name}"\ndescription = "{description}"\n\n[time]\n'
            f'end = {_fmt(end)}\ncourant = {_fmt(courant)}\n\n[[materials]]\n'
            f'name = "steel"\ndensity = {_fmt(RHO)}\nyoung = {_fmt(E)}\n'
            f'poisson = {_fmt(NU)}\n\n')
    blocks = ""
    sensor_y = 0.0

    def blk(bname, kind, x0, x1, y0, packing=None):
        s = (f'[[blocks]]\nname = "{bname}"\nkind = "{kind}"\nmaterial = "steel"\n'
             f'x = [{_fmt(x0)}, {_fmt(x1)}]\ny = [{_fmt(y0)}, 0.0]\ncell = {_fmt(h)}\n')
        if packing:
            s += f'packing = "{packing}"\n'
        if model and kind == "grid":
            s += f'model = "{model}"\n'
        return s + "\n"

    if method == "grid" and not reference_lattice:
        blocks += blk("half_space", "grid", xl, xr, -depth)
    elif method == "hybrid":
        if not xl < interface_x < xr:
            raise ValueError("the interface must lie inside the domain")
        blocks += blk("grid_left", "grid", xl, interface_x, -depth)
        blocks += blk("mca_right", "mca", interface_x, xr, -depth, "square")
    elif method == "mca" and reference_lattice:
        blocks += blk("mca", "mca", xl, xr, -depth, "square")
        blocks += blk("grid_strip", "grid", xr, xr + 2 * h, -depth)
    elif method == "grid" and reference_lattice:
        blocks += blk("grid", "grid", xl, xr, -depth)
        blocks += blk("mca_strip", "mca", xr, xr + 2 * h, -depth, "square")
    elif method == "mca":
        # centres on x = src_x + k d, top row d/2 below the surface
        blocks += blk("half_space", "mca", xl - 0.5 * h, xr + 0.5 * h, -depth, "square")
        sensor_y = -0.5 * h
    elif method == "mca_hex":
        # hex_x: rows at y0 + d/2 + m sqrt(3)/2 d; top row M at -d/2, one centre on src_x
        # (the block height must be whole cells: pick the row count M whose top row lies
        # closest to, and not above, y = -d/2; the gap is < 0.01 d)
        M, n = _hex_rows(depth / h)
        y0 = -n * h
        c = 0.5 + 0.5 * (M % 2)
        kx = int(round(half_width / h))
        x0 = src_x - (kx + c) * h
        blocks += (f'[[blocks]]\nname = "half_space"\nkind = "mca"\nmaterial = "steel"\n'
                   f'packing = "hex_x"\nx = [{_fmt(x0)}, {_fmt(2 * src_x - x0)}]\n'
                   f'y = [{_fmt(y0)}, 0.0]\ncell = {_fmt(h)}\n\n')
        sensor_y = -0.5 * h
    else:
        raise ValueError(f"unknown method {method!r}")
    num = ""
    if method == "grid" and not reference_lattice:
        num = "[grid]\nhourglass = 0.1\n\n"
    elif method == "hybrid" or method == "grid":
        num = "[grid]\nhourglass = 0.1\n\n[mca]\ncontacts = false\n\n"
    if method.startswith("mca"):
        num = "[mca]\ncontacts = false\n\n" + ("[grid]\nhourglass = 0.1\n\n"
                                              if reference_lattice else "")
    bcs = _top_traction(src_x - h, src_x + h, -LOAD)
    # grid-left / coupled-MCA-right faces on the surface, where the load is mis-distributed
    faces = {"hybrid": [interface_x],
             "grid": [xr] if reference_lattice else []}.get(method, [])
    if faces and compensate and (compensate != "auto" or traction_bug_present()):
        bcs = _compensated_load(src_x, faces[0], h)
    sens = ""
    for x in receivers:
        for side, sx in (("L", src_x - x), ("R", src_x + x)):
            sens += (f'[[sensors]]\nname = "{side}{x * 1e3:.0f}"\nx = {_fmt(sx)}\n'
                     f'y = {_fmt(sensor_y)}\n\n')
    if ray_radii:
        for r in ray_radii:
            q = r / math.sqrt(2.0)
            for side, sx in (("L", src_x - q), ("R", src_x + q)):
                sens += (f'[[sensors]]\nname = "ray{side}{r * 1e3:.0f}"\nx = {_fmt(sx)}\n'
                         f'y = {_fmt(-q)}\n\n')
    for x, zd in head_sensors:
        for side, sx in (("L", src_x - x), ("R", src_x + x)):
            sens += (f'[[sensors]]\nname = "head{side}{x * 1e3:.0f}"\nx = {_fmt(sx)}\n'
                     f'y = {_fmt(-zd)}\n\n')
    out = "[output]\n" + (f'dir = "{out_dir}"\n' if out_dir else "") + "sensor_interval = 1\n"
    if snapshot_times:
        out += "snapshot_times = [" + ", ".join(_fmt(s) for s in snapshot_times) + "]\n"
    return head + blocks + num + bcs + sens + out


def _hex_rows(depth_cells):
    """(M, n): hex_x top row index M and block height n cells, n - 1 - M sqrt(3)/2 in
    [0, 0.01) as small as possible, n >= depth_cells."""
    r = 0.5 * math.sqrt(3.0)
    m0 = int(math.ceil((depth_cells - 1.0) / r))
    best = None
    for M in range(m0, m0 + 240):
        n = math.ceil(1.0 + M * r - 1e-9)
        gap = n - 1.0 - M * r
        if best is None or gap < best[0] - 1e-12:
            best = (gap, M, n)
        if gap < 0.01:
            break
    return best[1], best[2]


def _compensated_load(src_x, xi, h):
    """Top traction segments that give the intended load split with the current (buggy)
    distribution next to a coupled block whose left face is at xi (grid on the left).

    The code gives a grid node s the length |[s - h/2, s + h/2] ∩ [x_lo, xi] ∩ seg|, and
    the first free automaton (x = xi + h) |[x_lo, xi + 1.5 h] ∩ seg|; the coupled
    automaton on the interface gets nothing. Target: T x |[s - h/2, s + h/2] ∩ [c-h, c+h]|
    on every surface point s. Segments (non-overlapping, amplitude factor a):
      source in the grid (c + h <= xi): the load, and [xi, xi + h] x (-2) cancelling its
        copy on the automaton at xi + h;
      source centred on the interface (c = xi): [xi - h, xi - h/2] x 1,
        [xi - h/2, xi] x 2 (the interface node gets its full 1/2 share), [xi, xi + h] x (-1)
        (automaton at xi + h: h/2 + h - h = h/2, its 1/4 share);
      source in the MCA (c - h >= xi + h/2): the plain load (no grid node touched; the
        first free automaton is reached only if c - h < xi + 1.5 h, not allowed).
    """
    c = src_x
    if abs(c - xi) < 1e-12:
        return (_top_traction(xi - h, xi - 0.5 * h, -LOAD)
                + _top_traction(xi - 0.5 * h, xi, -2.0 * LOAD)
                + _top_traction(xi, xi + h, 1.0 * LOAD))
    if c + h <= xi + 1e-12:
        return _top_traction(c - h, c + h, -LOAD) + _top_traction(xi, xi + h, 2.0 * LOAD)
    if c - h >= xi + 1.5 * h - 1e-12:
        return _top_traction(c - h, c + h, -LOAD)
    raise ValueError("source segment overlaps the interface region; use src_x = interface_x "
                     "or keep it >= 1.5 h away")


JOB_RAYS = (0.08, 0.10)                 # m, ray sensors of the committed hybrid jobs
JOB_HEAD = ((0.12, 0.03), (0.14, 0.03))  # m, (x, depth) of the head-wave sensors
JOB_SNAPSHOTS = (2.0e-5, 3.0e-5, 4.0e-5)
SRC_SHIFT = 0.02                         # m, source offset of the _src_grid / _src_mca jobs

_JOB_HEADER = """\
# Lamb's problem across a vertical grid/MCA interface (docs/theory.md#coupling-at-interfaces, #lamb-problem):
# {what}.
# Vertical Ricker line load (f0 = 125 kHz, delay 1.2e-5 s, -1e8 Pa over [c - h, c + h], the
# 1/4-1/2-1/4 split over three surface points) on a steel half-plane; Wilkins grid for
# x < 0, coupled square MCA (d = h = 1 mm, N = 1: 26 zones / automata per dominant S
# wavelength) for x > 0; the MCA free surface lies on the automata centres (half automata),
# so all surface sensors sit at y = 0. Sensors (names: offset from the source in mm, L/R
# = towards -x/+x): surface at c -+ 5 and 10 cm, 45-degree rays below the source at 8 and
# 10 cm, 3 cm deep at c -+ 12 and 14 cm for the head (conical) wave. The domain is
# centred on the source and sized so that no echo of its sides or bottom reaches a sensor
# before t_end; the step is the MCA's (0.5 x d/(sqrt 6 c_s) = 6.3e-8 s). Generated by
# `python tools/speed_accuracy.py --write-jobs`; checked by tests/test_lamb_hybrid.py.
#   mpiexec -n 2 hpc-mca run {path}
#   (4e4 zones + 4e4 automata, 920 steps)
{load}
"""
_LOAD_NOTE = {
    True: """\
# NOTE on the load: the several [[boundaries]] segments below work around a bug in the
# distribution of top tractions next to a coupled mca block (hpc_mca/mca/boundary.py,
# boundary_table: the first free automaton of the top row at x = d gets the tributary
# length [x_lo, 1.5 d] from the domain's left end, and the coupled automaton on the
# interface none, so the interface node only gets its grid-side half). With the plain
# segment [c - h, c + h] the code would load (x = -h, 0, +h) with (1/4, 1/4, 1) of the
# intended 2 h x 1e8 N/m on a centred source, and a source anywhere on the grid side
# would also load the automaton at x = +h with its full force. The segments give exactly
# the intended split (see tests/test_lamb_hybrid.py); once the bug is fixed regenerate
# this file: it will then have the single segment.""",
    False: "# The load is the single segment [c - h, c + h].",
}


def committed_jobs():
    """{path relative to ROOT: job text} of jobs/lamb_hybrid*.toml."""
    out = {}
    bug = traction_bug_present()
    for suffix, src, what, snaps in (
            ("", 0.0, "load centred on the interface, c = 0", JOB_SNAPSHOTS),
            ("_src_grid", -SRC_SHIFT, "load in the grid, c = -2 cm", ()),
            ("_src_mca", SRC_SHIFT, "load in the MCA, c = +2 cm", ())):
        path = f"jobs/lamb_hybrid{suffix}.toml"
        header = _JOB_HEADER.format(what=what, path=path, load=_LOAD_NOTE[bug])
        out[path] = lamb_job(
            "hybrid", 1e-3, src_x=src, ray_radii=JOB_RAYS, head_sensors=JOB_HEAD,
            snapshot_times=snaps,
            name=f"lamb_hybrid{suffix}", header=header, out_dir=f"output/lamb_hybrid{suffix}",
            description=f"Lamb problem across a vertical interface, {what}")
    return out


def write_jobs():
    for path, text in committed_jobs().items():
        with open(os.path.join(ROOT, path), "w") as f:
            f.write(text)
        print("wrote", path)


# ------------------------------------------------------------------------------------------
# analytic solution and error measures
# ------------------------------------------------------------------------------------------
def analytic_surface(t, x, h):
    """Analytic surface velocity (vx, vy; y up) at offset x (m) from the load centre for the
    three-point load of zone size h (force 2 h LOAD, 1/4-1/2-1/4 over x = -h, 0, h)."""
    from hpc_mca.analysis.lamb import lamb_surface_response_spread, ricker, ricker_derivative
    ux, uz = lamb_surface_response_spread(
        x, np.asarray(t, float), CP, CS, RHO, lambda s: ricker(s, F0, DELAY),
        source_derivative=lambda s: ricker_derivative(s, F0, DELAY), quantity="velocity",
        force=2 * h * LOAD, offsets=[-h, 0.0, h], weights=[0.25, 0.5, 0.25],
        source_end=DELAY + 2.0 / F0)
    return ux, -uz


def _taper_window(t, t_end, ramp):
    w = np.where(t <= t_end, 1.0, 0.0)
    r = (t > t_end - ramp) & (t <= t_end)
    w[r] = 0.5 * (1 + np.cos(np.pi * (t[r] - (t_end - ramp)) / ramp))
    return w


def xcorr_lag(a, b, dt):
    """Delay of b relative to a (s): cross-correlation peak, parabolic refinement."""
    a = np.asarray(a) - np.mean(a)
    b = np.asarray(b) - np.mean(b)
    c = np.correlate(b, a, mode="full")
    k = int(np.argmax(c))
    frac = 0.0
    if 0 < k < len(c) - 1:
        y0, y1, y2 = c[k - 1], c[k], c[k + 1]
        frac = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return (k - (len(a) - 1) + frac) * dt


def arrival_error(t, num, ana, x, c, half):
    """Relative arrival-time error (lag / (|x|/c)) of ``num`` vs ``ana`` in a Tukey window
    +-half (s) around the theoretical arrival DELAY + |x|/c."""
    dt = 0.25 * (t[1] - t[0])
    tc = DELAY + abs(x) / c
    tu = np.arange(tc - half, tc + half, dt)
    taper = np.ones(len(tu))
    m = len(tu) // 5
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(m) / m))
    taper[:m] = ramp
    taper[-m:] = ramp[::-1]
    wa = np.interp(tu, t, ana) * taper
    wn = np.interp(tu, t, num) * taper
    return xcorr_lag(wa, wn, dt) / (abs(x) / c)


def misfits(t, records, h, comp="vy"):
    """Error measures of surface velocity records.

    records : {offset x from the source (m, signed): v_y (comp "vy") or v_x (comp "vx")
    array (m/s) on t (s)}. Returns a dict with l2, l2_pre (all records), dt_rayleigh, dt_p
    (mean over the records at the largest |x|) and per-record l2 ("l2_<x mm>"), all
    against the analytic component ``comp`` (:func:`analytic_surface`)."""
    num2 = den2 = pnum2 = pden2 = 0.0
    out = {}
    far = max(abs(x) for x in records)
    dr, dp = [], []
    for x, v in records.items():
        va = analytic_surface(t, x, h)[0 if comp == "vx" else 1]
        w = (t <= record_end(x)).astype(float)
        wp = _taper_window(t, DELAY + abs(x) / CR - 0.75 / F0, 0.25 / F0)
        e2, a2 = np.sum(w * (v - va) ** 2), np.sum(w * va ** 2)
        num2 += e2
        den2 += a2
        pnum2 += np.sum(wp * (v - va) ** 2)
        pden2 += np.sum(wp * va ** 2)
        out[f"l2_{x * 1e3:+.0f}"] = math.sqrt(e2 / a2)
        if abs(abs(x) - far) < 1e-9:
            dr.append(arrival_error(t, v, va, x, CR, 1.0 / F0))
            dp.append(arrival_error(t, v, va, x, CP, 0.8 / F0))
    out["l2"] = math.sqrt(num2 / den2)
    out["l2_pre"] = math.sqrt(pnum2 / pden2)
    out["dt_rayleigh"] = float(np.mean(dr))
    out["dt_p"] = float(np.mean(dp))
    return out


def velocity_times(t, step=None):
    """Times at which the recorded velocities live, for records without ``velocity_time``
    (sensors.nc of earlier releases). hpc_mca samples the sensors after the
    step n -> n+1 and stamps them t^{n+1}, but a leapfrog velocity is v^{n+1/2}: it
    belongs to (t^n + t^{n+1})/2, half a step earlier (a first-order time shift, 0.25
    h/c_p for the grid at Courant 0.5; it made the pre-Rayleigh error look first order).
    Returns the midpoints (t[k-1] + t[k])/2 with t[-1] = 0, which needs a sample after
    every step from the first (``sensor_interval = 1``): given ``step`` (the record's step
    numbers), a record with gaps is refused (ValueError) rather than shifted wrongly."""
    t = np.asarray(t, float)
    if step is not None:
        step = np.asarray(step)
        if step.size and (step[0] != 1 or np.any(np.diff(step) != 1)):
            raise ValueError("velocity_times needs a sample after every step "
                             "(output.sensor_interval = 1, from step 1)")
    return 0.5 * (t + np.concatenate([[0.0], t[:-1]]))


def surface_records(ds, src_x=0.0, names=None, comp="vy"):
    """{signed offset from the source (m): velocity component ``comp`` ("vy" or "vx", m/s)}
    of the surface sensors named L<mm>/R<mm>."""
    out = {}
    for k, nm in enumerate(ds.sensor_name.values):
        nm = str(nm)
        if names is not None and nm not in names:
            continue
        if nm[:1] in "LR" and nm[1:].isdigit():
            out[float(ds.x.values[k]) - src_x] = ds[comp].values[:, k]
    return out


# ------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------
def python_exe():
    return sys.executable


def run_hpc_mca(text, out_dir, ranks=2, timeout=3600):
    """Run a job with the CLI (under mpiexec with ``ranks`` > 1); returns summary.json."""
    os.makedirs(out_dir, exist_ok=True)
    job = os.path.join(out_dir, "job_in.toml")
    with open(job, "w") as f:
        f.write(text)
    cmd = [python_exe(), "-m", "hpc_mca", "run", job, "--out", out_dir, "--overwrite"]
    if ranks and ranks > 1:
        mpi = os.path.join(os.path.dirname(python_exe()), "mpiexec")
        cmd = [mpi if os.path.exists(mpi) else "mpiexec", "-n", str(ranks)] + cmd
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"run failed ({res.returncode}): {res.stderr[-2000:]}")
    with open(os.path.join(out_dir, "summary.json")) as f:
        summ = json.load(f)
    summ["process_wall_s"] = wall
    return summ


def read_sensors(out_dir):
    import xarray as xr
    with xr.open_dataset(os.path.join(out_dir, "sensors.nc")) as ds:
        return ds.load()


DEVITO_PYTHON = None
"""The devito venv's python (set by ``--devito-python``; else $DEVITO_PYTHON)."""


def devito_python():
    """The python of the separate devito venv: ``--devito-python`` or $DEVITO_PYTHON (no
    default path: devito is not a dependency of hpc_mca); None if neither names a file."""
    p = DEVITO_PYTHON or os.environ.get("DEVITO_PYTHON")
    return p if p and os.path.exists(p) else None


def run_devito(h, out_dir, threads=2, timeout=3600, space_order=2):
    """tools/devito_lamb.py on the same problem (space order 2 or 4); returns (t,
    {offset: v_y}, summary)."""
    py = devito_python()
    if py is None:
        raise FileNotFoundError("no devito venv")
    X, Y = domain_size(RECEIVERS, h)
    rec = sorted([-x for x in RECEIVERS] + list(RECEIVERS))
    par = dict(h=h, rho=RHO, cp=CP, cs=CS, f0=F0, delay=DELAY, load=LOAD, xl=-X, xr=X,
               depth=Y, src_x=0.0, end=record_end(max(RECEIVERS)), receivers=rec,
               threads=threads, courant=COURANT, space_order=space_order)
    os.makedirs(out_dir, exist_ok=True)
    out = os.path.join(out_dir, "devito.npz")
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(threads))
    t0 = time.perf_counter()
    res = subprocess.run([py, os.path.join(ROOT, "tools", "devito_lamb.py"), json.dumps(par),
                          out], capture_output=True, text=True, timeout=timeout, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"devito failed: {res.stderr[-2000:]}")
    d = np.load(out)
    summ = dict(wall_s=float(d["wall"]), compile_s=float(d["compile"]),
                process_wall_s=time.perf_counter() - t0, steps=int(d["steps"]),
                zones=int(d["points"]), automata=0)
    return d["t"], {float(x): v for x, v in zip(d["receivers"], d["vy"])}, summ


# ------------------------------------------------------------------------------------------
# the study
# ------------------------------------------------------------------------------------------
METHODS = {
    "grid": ("Wilkins grid", dict(method="grid")),
    "linear": ("grid, model = \"linear\" (tuned hourglass stiffness)",
               dict(method="grid", model="linear")),
    "linear09": ("grid, model = \"linear\", Courant 0.9",
                 dict(method="grid", model="linear", courant=0.9)),
    "mca": ("MCA square", dict(method="mca")),
    "mca_hex": ("MCA hex_x (face rows with area 5/4)", dict(method="mca_hex")),
    "mca_hex_plain": ("MCA hex_x, plain face rows (before)", None),
    "mca_nc": ("MCA square, node-centred (hybrid's lattice)",
               dict(method="mca", reference_lattice=True)),
    "hybrid": ("hybrid grid|MCA, load on the interface", dict(method="hybrid")),
    "hybrid_linear": ("hybrid, its grid side model = \"linear\"",
                      dict(method="hybrid", model="linear")),
    "devito": ("devito O(2,2) staggered, image surface", None),
    "devito4": ("devito O(2,4) staggered, image surface", None),
}
PLAIN_ROWS = ("mca_hex_plain",)
"""Methods the chart shows from an earlier version's CSV rows (this version cannot run them:
the hex face-row area is no job option)."""
DEFAULT_METHODS = ("grid", "linear", "mca", "mca_hex", "mca_nc", "hybrid", "devito",
                   "devito4")
DEFAULT_LEVELS = (4.0, 2.0, 1.0, 0.5)          # h in mm: 6.4, 12.9, 25.7, 51.5 zones/lambda_S
QUICK_LEVELS = (4.0, 2.0, 1.0)
EXTRA_LEVELS = {"devito": (0.25,), "devito4": (0.25,)}             # cheap: one more doubling by default


def hybrid_asymmetry(ds):
    """max over the surface receiver pairs of max_t |v(x) - M v(-x)| / peak (v_x odd, v_y
    even), in percent of the pair's peak |v|."""
    names = [str(n) for n in ds.sensor_name.values]
    worst = 0.0
    for x in RECEIVERS:
        nm = f"{x * 1e3:.0f}"
        if f"L{nm}" not in names:
            continue
        L, R = names.index(f"L{nm}"), names.index(f"R{nm}")
        t = ds.time.values
        w = t <= record_end(x)
        for comp, sgn in (("vx", -1.0), ("vy", 1.0)):
            vl, vr = ds[comp].values[w, L], ds[comp].values[w, R]
            peak = max(np.abs(vl).max(), np.abs(vr).max(), 1e-300)
            worst = max(worst, np.abs(vr - sgn * vl).max() / peak)
    return worst


def run_case(key, h_mm, work_dir, ranks=2):
    """One run; returns the CSV row (dict)."""
    h = h_mm * 1e-3
    out = os.path.join(work_dir, f"{key}_h{h_mm:g}mm")
    row = dict(method=key, h_mm=h_mm, zones_per_lambda_s=LAMBDA_S / h)
    if key.startswith("devito"):
        t, recs, summ = run_devito(h, out, threads=ranks,
                                   space_order=4 if key == "devito4" else 2)
        row["ranks_or_threads"] = ranks
    else:
        kw = dict(METHODS[key][1])
        text = lamb_job(kw.pop("method"), h, **kw)
        summ = run_hpc_mca(text, out, ranks=ranks)
        ds = read_sensors(out)
        # hpc_mca records the velocities' own time (sensors.nc velocity_time); records
        # without it: the midpoints, which need a sample after every step
        t = (ds.velocity_time.values if "velocity_time" in ds
             else velocity_times(ds.time.values, ds.step.values))
        recs = surface_records(ds)
        row["ranks_or_threads"] = ranks
        # v_x: the same whole-record L2 (devito records only v_z at the surface; its v_x
        # lives half a cell below it, so it has no l2_vx)
        row["l2_vx"] = misfits(t, surface_records(ds, comp="vx"), h, comp="vx")["l2"]
        if key.startswith("hybrid"):
            row["mirror_asym"] = hybrid_asymmetry(ds)
    m = misfits(t, recs, h)
    steps = int(summ["steps"])
    row.update(steps=steps, zones=int(summ.get("zones", 0)),
               automata=int(summ.get("automata", 0)),
               work=steps * (int(summ.get("zones", 0)) + int(summ.get("automata", 0))),
               wall_s=float(summ["wall_s"]))
    row.update(m)
    return row


CSV_FIELDS = ["method", "h_mm", "zones_per_lambda_s", "ranks_or_threads", "steps", "zones",
              "automata", "work", "wall_s", "l2", "l2_vx", "l2_pre", "dt_rayleigh", "dt_p",
              "l2_-50", "l2_+50", "l2_-100", "l2_+100", "mirror_asym", "measured"]


def write_csv(rows, path):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def read_csv(path):
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if v in ("", None):
                    continue
                if k in ("method", "measured"):
                    row[k] = v
                elif k in ("ranks_or_threads", "steps", "zones", "automata"):
                    row[k] = int(float(v))
                else:
                    row[k] = float(v)
            rows.append(row)
    return rows


def plot(rows, path, cores="2 cores", note=""):
    """The chart: accuracy against resolution (top row: does not depend on the machine's
    load) and against the run's wall time (bottom row), for v_y and v_x."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(17, 10))
    misfit = "relative L2 misfit (-)"
    top = (("l2", "whole-record L2 of v_y", misfit),
           ("l2_vx", "whole-record L2 of v_x (devito: not recorded)", misfit),
           ("dt_rayleigh", "Rayleigh arrival-time error at 10 cm",
            "|arrival-time error| / travel time (-)"))
    bottom = (("l2", "whole-record L2 of v_y", misfit),
              ("l2_vx", "whole-record L2 of v_x (devito: not recorded)", misfit),
              ("l2_pre", "L2 of v_y before the Rayleigh pulse", misfit))
    keys = [k for k in METHODS if any(r["method"] == k for r in rows)]
    styles = {}
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, k in enumerate(k for k in METHODS if k not in PLAIN_ROWS):
        styles[k] = dict(marker="os^vD<>ph*"[n % 10], color=colors[n % len(colors)], ls="-")
    # a chart-only "before" curve: its method's colour and marker, dashed, open symbols
    styles["mca_hex_plain"] = dict(styles["mca_hex"], ls="--", mfc="none")
    for axrow, panels, xcol, xlabel in (
            (axes[0], top, "zones_per_lambda_s",
             "zones (automata, grid points) per dominant S wavelength lambda_S (-)"),
            (axes[1], bottom, "wall_s", f"wall time of the run (s), {cores}")):
        for ax, (col, title, ylabel) in zip(axrow, panels):
            for k in keys:
                rr = sorted((r for r in rows if r["method"] == k and col in r),
                            key=lambda r: -r["h_mm"])
                if not rr:
                    continue
                xs = [r[xcol] for r in rr]
                ys = [max(abs(r[col]), 1e-5) for r in rr]
                ax.loglog(xs, ys, label=METHODS[k][0], **styles[k])
                if xcol == "wall_s":
                    for r, xv, yv in zip(rr, xs, ys):
                        ax.annotate(f"{r['zones_per_lambda_s']:.0f}", (xv, yv), fontsize=7,
                                    textcoords="offset points", xytext=(3, 3))
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.set_title(title, fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            if col in ("l2", "l2_vx"):
                ax.axhline(0.10, color="k", lw=0.8, ls=":")
                ax.axhline(0.03, color="r", lw=0.8, ls=":")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=9,
               title="dotted lines: 10 % and 3 %; devito O(2,2) and O(2,4) from h = 2 mm "
               "(at 4 mm its grid has no point on the receivers)", title_fontsize=9)
    fig.suptitle("Lamb problem, steel, Ricker 125 kHz, surface receivers at 1.9 and 3.9 "
                 "lambda_S (bottom-row labels: zones per lambda_S)"
                 + (f"\n{note}" if note else ""), fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def print_table(rows, out=sys.stdout, header=True):
    hdr = (f"{'method':8s} {'h/mm':>5s} {'z/lamS':>6s} {'steps':>6s} {'items':>8s} "
           f"{'work':>9s} {'wall/s':>7s} {'L2':>7s} {'p':>5s} {'L2pre':>7s} {'p':>5s} "
           f"{'dtR':>7s} {'dtP':>7s} {'L2(-10)':>8s} {'L2(+10)':>8s} {'asym':>6s}")
    if header:
        print(hdr, file=out)
    prev = {}
    for r in rows:
        pk = prev.get(r["method"])
        p1 = p2 = ""
        if pk is not None and pk["h_mm"] == 2 * r["h_mm"]:
            p1 = f"{math.log2(pk['l2'] / r['l2']):5.2f}"
            p2 = f"{math.log2(pk['l2_pre'] / r['l2_pre']):5.2f}"
        prev[r["method"]] = r
        asym = f"{r['mirror_asym']:6.1%}" if "mirror_asym" in r else ""
        print(f"{r['method']:8s} {r['h_mm']:5.2f} {r['zones_per_lambda_s']:6.1f} "
              f"{r['steps']:6d} {r['zones'] + r['automata']:8d} {r['work']:9.2e} "
              f"{r['wall_s']:7.1f} {r['l2']:7.2%} {p1:>5s} {r['l2_pre']:7.2%} {p2:>5s} "
              f"{r['dt_rayleigh']:+7.2%} {r['dt_p']:+7.2%} {r['l2_-100']:8.2%} "
              f"{r['l2_+100']:8.2%} {asym}", file=out, flush=True)


def _cores(ranks):
    return f"{ranks} MPI rank{'s' if ranks > 1 else ''} / OpenMP thread{'s' if ranks > 1 else ''}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="3 resolutions (h = 4, 2, 1 mm), grid and hybrid only")
    ap.add_argument("--methods", help="comma list of " + ", ".join(METHODS))
    ap.add_argument("--levels", help="comma list of h in mm (default 4,2,1,0.5)")
    ap.add_argument("--out", default=os.path.join(ROOT, "output", "speed_accuracy"))
    ap.add_argument("--ranks", type=int, default=2, help="MPI ranks / devito threads")
    ap.add_argument("--note", default="", help="text added to the chart's title (e.g. the "
                    "load average of the run)")
    ap.add_argument("--devito-python", metavar="PATH",
                    help="python of the devito venv (default: $DEVITO_PYTHON)")
    ap.add_argument("--write-jobs", action="store_true",
                    help="(re)write jobs/lamb_hybrid*.toml and exit")
    ap.add_argument("--replot", action="store_true",
                    help="redraw OUT/speed_accuracy.png (and the table) from OUT's CSV")
    args = ap.parse_args(argv)
    if args.write_jobs:
        write_jobs()
        return []
    if args.replot:
        rows = read_csv(os.path.join(args.out, "speed_accuracy.csv"))
        print_table(rows)
        plot(rows, os.path.join(args.out, "speed_accuracy.png"), cores=_cores(args.ranks),
             note=args.note)
        return rows
    methods = (args.methods.split(",") if args.methods else
               (["grid", "hybrid"] if args.quick else list(DEFAULT_METHODS)))
    for m in methods:
        if m not in METHODS:
            ap.error(f"unknown method {m!r}")
        if m in PLAIN_ROWS:
            ap.error(f"method {m!r} is only charted from an earlier version's CSV rows "
                     "(--replot); it cannot be run with this version")
    levels = ([float(v) for v in args.levels.split(",")] if args.levels else
              list(QUICK_LEVELS if args.quick else DEFAULT_LEVELS))
    global DEVITO_PYTHON
    DEVITO_PYTHON = args.devito_python
    if any(m.startswith("devito") for m in methods) and devito_python() is None:
        print("no devito python (give --devito-python PATH or set DEVITO_PYTHON to the "
              "python of a venv with 'pip install devito'): skipping the devito curves",
              flush=True)
        methods = [m for m in methods if not m.startswith("devito")]
    os.makedirs(args.out, exist_ok=True)
    work = os.path.join(args.out, "runs")
    rows = []
    t_start = time.perf_counter()
    print(f"Lamb problem: lambda_S = {LAMBDA_S * 1e3:.2f} mm, receivers +-{RECEIVERS} m; "
          f"methods {methods}; h = {levels} mm", flush=True)
    for m in methods:
        lv = list(levels)
        if not args.levels and not args.quick:
            lv += [v for v in EXTRA_LEVELS.get(m, ()) if v not in lv]
        for h_mm in sorted(lv, reverse=True):
            rows.append(run_case(m, h_mm, work, ranks=args.ranks))
            print_table([rows[-1]], header=len(rows) == 1)
            write_csv(rows, os.path.join(args.out, "speed_accuracy.csv"))
    print(f"\nall runs: {time.perf_counter() - t_start:.0f} s\n")
    print_table(rows)
    write_csv(rows, os.path.join(args.out, "speed_accuracy.csv"))
    plot(rows, os.path.join(args.out, "speed_accuracy.png"), cores=_cores(args.ranks),
             note=args.note)
    print(f"wrote {os.path.join(args.out, 'speed_accuracy.csv')} and speed_accuracy.png")
    return rows


if __name__ == "__main__":
    main()
