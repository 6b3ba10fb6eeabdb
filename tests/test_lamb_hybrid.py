"""Lamb's problem across a vertical grid/MCA interface: jobs/lamb_hybrid.toml (load centred
on the interface, grid x < 0, MCA x > 0), jobs/lamb_hybrid_src_grid.toml and
jobs/lamb_hybrid_src_mca.toml (load 2 cm into either region). docs/theory.md#coupling-at-interfaces, #lamb-problem.

Jobs, the analytic reference and the error measures come from tools/speed_accuracy.py
(:func:`lamb_job`, :func:`misfits`); the arrival measures from tests/test_lamb_grid.py.
References for the coupling checks are the two pure discretisations on the same lattice and
with the same (MCA-limited) time step: "grid" = Wilkins grid with a 2-automata coupled MCA
strip at the far right edge, "mca" = the hybrid's node-centred square automata (half
automata on the faces, free surface on their centres) with a 2-zone grid strip at the far
right edge; both strips are beyond the reach of the records.

Resolution: h = 1 mm is 25.7 zones per dominant S wavelength (f0 = 125 kHz), h = 2 mm 12.9.
Cost: five 1 mm runs (2 ranks) and four 2 mm runs, about a minute on 2 cores; the
expensive resolution study (h down to 0.5 mm, all methods, devito) is
tools/speed_accuracy.py. Velocities are compared at their own (half-step) times, see
speed_accuracy.velocity_times.

The same checks run on other joints (slow): a hex_y block (its close-packed columns along
the interface, jobs/lamb_hybrid_hex*.toml), automata of h/2 and h/3, with and without
sub-steps (``VARIANTS``; tools/interface_jobs.py:lamb_interface_job builds their jobs and
references). A hex sensor reads the automaton nearest to it, which can lie a fraction of d
from the sensor: arrivals and ray speeds use the positions read (:func:`_read_at`).

Found while writing these tests and fixed since: a top traction next to a coupled mca
block was mis-distributed (hpc_mca/mca/boundary.py took the domain's ends for the first
free automaton). test_top_traction_split_across_interface and
test_plain_load_hybrid_matches_pure_methods guard it; speed_accuracy.traction_bug_present()
now reports False and the jobs carry the plain load.
"""
import math
import os
import sys

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_cli, run_inprocess
from test_lamb_grid import _apparent_speed

sys.path.insert(0, os.path.join(ROOT, "tools"))
import speed_accuracy as sa  # noqa: E402

H1, H2 = 1e-3, 2e-3
JOBS = {k: os.path.join(ROOT, "jobs", f"lamb_hybrid{k}.toml")
        for k in ("", "_src_grid", "_src_mca")}
S0 = sa.SRC_SHIFT
BUG = ("top tractions next to a coupled mca block are mis-distributed "
       "(hpc_mca/mca/boundary.py boundary_table): coupled automata are dropped before the "
       "tributary lengths are computed and the side extent is the domain's, so the first "
       "free automaton of the top row (x = +d) represents [x_lo, 1.5 d] - it takes the "
       "load of any segment on the grid side - and the interface node gets only its "
       "grid-side half [-h/2, 0]; a centred load [-h, h] becomes 1/4, 1/4, 1 (x = -h, 0, "
       "+h) instead of 1/4, 1/2, 1/4")


# ------------------------------------------------------------------------------------------
# runs (built once per module, on demand)
# ------------------------------------------------------------------------------------------
# variant: (packing, N = h/d, substeps); "square" is the committed N = 1 jobs above
VARIANTS = {"square": ("square", 1, 1), "hex": ("hex_y", 1, 1),
            "square_N2": ("square", 2, 1), "square_N2_sub": ("square", 2, 2),
            "hex_N2": ("hex_y", 2, 1), "hex_N2_sub": ("hex_y", 2, 2),
            "square_N3": ("square", 3, 1), "square_N3_sub": ("square", 3, 3),
            "hex_N3": ("hex_y", 3, 1), "hex_N3_sub": ("hex_y", 3, 3)}
# the small automata (N = 2, 3) are the extended tier (HPC_MCA_EXTENDED=1 pytest -m
# extended), outside the default suite's time budget: square_N2_sub's five runs took 56 s
# (grid reference) to 395 s (automata reference) each on 2 ranks of a loaded 2-core machine,
# 18 min in all (square_N2: 15 min); the first test of a variant waits for up to two of
# them, hence its own timeout (the suite's 600 s cut it off there). Measured values of
# square_N2 and square_N2_sub (all checks met): docs/theory.md#lamb-problem.
SLOW_VARIANTS = [pytest.param(v, marks=(pytest.mark.slow,) if v == "hex" else
                              (pytest.mark.slow, pytest.mark.extended,
                               pytest.mark.timeout(3600)))
                 for v in VARIANTS if v != "square"]
ALL_VARIANTS = ["square"] + SLOW_VARIANTS
_SQUARE_KEYS = {"hyb": "hyb1", "src_grid": "src_grid1", "src_mca": "src_mca1",
                "grid": "grid1", "mca": "mca1"}
HEX_JOBS = {k: os.path.join(ROOT, "jobs", f"lamb_hybrid_hex{k}.toml")
            for k in ("", "_src_grid", "_src_mca")}


def _key(variant, job):
    """runs() key of ``job`` (hyb, src_grid, src_mca, grid, mca) of a variant."""
    return _SQUARE_KEYS[job] if variant == "square" else f"{variant}:{job}"


def _job_text(key):
    if ":" in key:
        from interface_jobs import lamb_interface_job
        variant, job = key.split(":")
        packing, n, sub = VARIANTS[variant]
        if variant == "hex" and job in ("hyb", "src_grid", "src_mca"):
            path = HEX_JOBS[{"hyb": "", "src_grid": "_src_grid", "src_mca": "_src_mca"}[job]]
            with open(path) as f:
                return f.read(), 2
        # a reference has its source where the hybrid it is compared with has it (a hex
        # lattice is not translation invariant by the 2 cm shift, a square one is)
        src = {"hyb": "centred", "src_grid": "grid", "src_mca": "mca", "grid": "grid",
               "mca": "mca"}[job]
        ref = job if job in ("grid", "mca") else None
        return lamb_interface_job(packing, n, sub, src=src, reference=ref,
                                  name=key.replace(":", "_")), 2
    rays = sa.JOB_RAYS
    snaps = sa.JOB_SNAPSHOTS
    if key in ("hyb1", "src_grid1", "src_mca1"):
        path = JOBS[{"hyb1": "", "src_grid1": "_src_grid", "src_mca1": "_src_mca"}[key]]
        with open(path) as f:
            return f.read(), 2
    h = H1 if key.endswith("1") else H2
    if key.startswith("grid"):
        return sa.lamb_job("grid", h, reference_lattice=True, ray_radii=rays,
                           snapshot_times=snaps), (2 if h == H1 else None)
    if key.startswith("mca"):
        return sa.lamb_job("mca", h, reference_lattice=True, ray_radii=rays,
                           snapshot_times=snaps), (2 if h == H1 else None)
    if key == "hyb2":
        return sa.lamb_job("hybrid", h, ray_radii=rays, snapshot_times=snaps), None
    if key == "plain2":
        return sa.lamb_job("hybrid", h, ray_radii=rays, compensate=False), None
    raise KeyError(key)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    cache = {}

    def get(key):
        if key not in cache:
            import time

            start = time.perf_counter()
            text, ranks = _job_text(key)
            d = tmp_path_factory.mktemp(key)
            if ranks:
                job = d / "job.toml"
                job.write_text(text)
                # d = h/3 (350 000 automata, 2758 steps) ran past 900 s on the loaded
                # 2-core machine while its kernels compiled; the tests' own timeouts
                # bound the whole
                res = run_cli(["run", str(job), "--out", str(d / "out")], ranks=ranks,
                              cwd=d, timeout=3000 if ":" in key else 900)
                assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
                out = str(d / "out")
            else:
                out = run_inprocess(text, d).out_dir
            cache[key] = (out, read_sensors(out))
            print(f"run {key}: {time.perf_counter() - start:.0f} s on {ranks or 1} rank(s)")
        return cache[key]

    return get


def _col(ds, name):
    return [str(n) for n in ds.sensor_name.values].index(name)


_READ_CACHE = {}


def _read_at(out_dir):
    """{sensor name: (x, y)} where each sensor of the run reads: the grid node nearest to
    it, or the automaton nearest to it (docs/theory.md, engine.sensors), m."""
    if out_dir in _READ_CACHE:
        return _READ_CACHE[out_dir]
    import xarray as xr

    from hpc_mca.config import parse_job
    from hpc_mca.engine.sensors import nearest_automata
    from hpc_mca.scenes.build import grid_parts, mca_global_system

    with xr.open_dataset(os.path.join(out_dir, "sensors.nc")) as ds:
        job = parse_job(ds.attrs["job_text"])
    geoms = grid_parts(job)
    system, _ = mca_global_system(job, geoms)
    gids = nearest_automata(job.sensors, geoms, system.a)
    out = {}
    for k, sen in enumerate(job.sensors):
        if k in gids:
            i = int(np.flatnonzero(system.a["gid"] == gids[k])[0])
            out[sen.name] = (float(system.a["x"][i]), float(system.a["y"][i]))
        else:
            g = [g for g in geoms if g.x0 - 1e-12 <= sen.x <= g.x0 + g.nxz * g.h + 1e-12][0]
            out[sen.name] = (g.x0 + round((sen.x - g.x0) / g.h) * g.h,
                             g.y0 + round((sen.y - g.y0) / g.h) * g.h)
    _READ_CACHE[out_dir] = out
    return out


def _rec(ds, name, comp):
    return ds[comp].values[:, _col(ds, name)]


class _Checks:
    """The measured values of one test against their bars: each is printed (``pytest -rP``
    shows them, the numbers quoted in the README and docs/theory.md come from there) and
    the test fails listing every value that missed its bar, not only the first."""

    def __init__(self, variant):
        self.variant = variant
        self.missed = []

    def add(self, label, value, ok, shown):
        line = f"{self.variant}: {label}: {shown}"
        print(line + ("" if ok else "  <- MISSED"))
        if not ok:
            self.missed.append(line)

    def done(self):
        assert not self.missed, "; ".join(self.missed)


# ------------------------------------------------------------------------------------------
# job files and the load distribution
# ------------------------------------------------------------------------------------------
def _intended_split(c, h):
    return {round(c - h, 9): 0.5 * h, round(c, 9): h, round(c + h, 9): 0.5 * h}


def _nonzero(lengths):
    return {k: v for k, v in lengths.items() if abs(v) > 1e-12}


@pytest.mark.parametrize("suffix,c", [("", 0.0), ("_src_grid", -S0), ("_src_mca", S0)],
                         ids=["centred", "src_grid", "src_mca"])
def test_committed_jobs(suffix, c):
    # the job files are the generator's output; grid for x < 0, coupled square automata
    # of size h for x > 0, sensors at mirror positions about the source; and the load the
    # solver actually distributes is the 1/4-1/2-1/4 split over c - h, c, c + h (total
    # 2 h x 1e8 N/m) - with the workaround segments while the traction bug is present
    from hpc_mca.config import load_job

    path = JOBS[suffix]
    with open(path) as f:
        text = f.read()
    assert text == sa.committed_jobs()[f"jobs/lamb_hybrid{suffix}.toml"], \
        "job file differs from `python tools/speed_accuracy.py --write-jobs`"
    job = load_job(path)
    kinds = {b.kind: b for b in job.blocks}
    assert kinds["grid"].x1 == 0.0 and kinds["mca"].x0 == 0.0
    assert kinds["mca"].packing == "square" and kinds["mca"].cell == kinds["grid"].cell == H1
    got = _nonzero(sa.load_lengths(text))
    want = _intended_split(c, H1)
    assert got.keys() == want.keys() and all(np.isclose(got[k], want[k], rtol=1e-9)
                                             for k in want), got
    pos = {s.name: (s.x, s.y) for s in job.sensors}
    for name, (x, y) in pos.items():
        twin = name.replace("L", "#").replace("R", "L").replace("#", "R")
        assert np.isclose(pos[twin][0] - c, -(x - c)) and pos[twin][1] == y


def test_committed_hex_jobs():
    # jobs/lamb_hybrid_hex*.toml are the generator's output: the square jobs with a hex_y
    # block (d = h) laid from the interface, the same load segments and sensors
    from interface_jobs import lamb_hex_jobs

    from hpc_mca.config import load_job

    for path, text in lamb_hex_jobs().items():
        with open(os.path.join(ROOT, path)) as f:
            assert f.read() == text, f"{path} differs from `python tools/interface_jobs.py`"
        job = load_job(os.path.join(ROOT, path))
        kinds = {b.kind: b for b in job.blocks}
        assert kinds["grid"].x1 == 0.0 and kinds["mca"].x0 == 0.0
        assert kinds["mca"].packing == "hex_y" and kinds["mca"].cell == H1
        square = load_job(JOBS[path[len("jobs/lamb_hybrid_hex"):-len(".toml")]])
        assert [(s.name, s.x, s.y) for s in job.sensors] == \
            [(s.name, s.x, s.y) for s in square.sensors]
        assert [(b.side, b.a, b.b) for b in job.boundaries] == \
            [(b.side, b.a, b.b) for b in square.boundaries]


@pytest.mark.mpi
@pytest.mark.slow
def test_hex_lamb_bitwise_identical_on_1_2_3_ranks(tmp_path):
    # the centred hex job, 300 steps (the load's pulse has crossed the interface and the
    # coupled hex column, whose automata the strips share at their edges)
    with open(HEX_JOBS[""]) as f:
        text = f.read()
    job = tmp_path / "job.toml"
    job.write_text(text.replace("end = ", "# end = ", 1).replace("[time]\n",
                                                                  "[time]\nsteps = 300\n", 1))
    states = []
    for n in (1, 2, 3):
        dump = tmp_path / f"s{n}.npz"
        res = run_cli(["run", str(job), "--out", str(tmp_path / f"o{n}"), "--dump-state",
                       str(dump)], ranks=n, cwd=tmp_path, timeout=900)
        assert res.returncode == 0, res.stderr[-2000:]
        states.append(np.load(dump))
    for st in states[1:]:
        for k in states[0].files:
            assert np.array_equal(st[k], states[0][k]), k


@pytest.mark.parametrize("c", [0.0, -S0], ids=["centred", "src_grid"])
def test_top_traction_split_across_interface(c):
    # the plain load segment [c - h, c + h] must be distributed 1/4-1/2-1/4 by tributary
    # length over the surface points c - h, c, c + h (grid nodes and free automata alike,
    # the interface node counting both its halves) and nothing else: as README.md says
    # for grid and MCA alone. Measured now: c = 0 gives 0.5, 0.5, 2.0 mm (of 0.5, 1, 0.5);
    # c = -2 cm gives the right split plus 2.0 mm on the automaton at x = +1 mm.
    text = sa.lamb_job("hybrid", H1, src_x=c, half_width=0.04, depth=0.01,
                       receivers=(0.01,), compensate=False)
    got = _nonzero(sa.load_lengths(text))
    want = _intended_split(c, H1)
    assert got.keys() == want.keys(), got
    for k in want:
        assert np.isclose(got[k], want[k], rtol=1e-9), (k, got[k], want[k])


def test_plain_load_hybrid_matches_pure_methods(runs):
    # the job as a user writes it (one load segment centred on the interface), 2 mm:
    # its left half must match the pure grid and its right half the pure MCA within the
    # bars of test_hybrid_halves_match_pure_methods at this resolution (6 % / 12 % of the
    # peak; the compensated load gives 4-5 % / 8-9 %). With the bug the MCA side gets
    # 1.5 times the load: ~50 %.
    _, hyb = runs("plain2")
    _, grid = runs("grid2")
    _, mca = runs("mca2")
    for side, ref, bar in (("L", grid, 0.06), ("R", mca, 0.12)):
        for x in (50, 100):
            for comp in ("vx", "vy"):
                a, b = _rec(hyb, f"{side}{x}", comp), _rec(ref, f"{side}{x}", comp)
                w = hyb.time.values <= sa.record_end(x * 1e-3)
                err = np.abs(a - b)[w].max() / np.abs(b[w]).max()
                assert err < bar, f"{side}{x} {comp}: {err:.1%}"


# ------------------------------------------------------------------------------------------
# arrivals against the analytic solution
# ------------------------------------------------------------------------------------------
@pytest.mark.mpi
@pytest.mark.parametrize("variant", ALL_VARIANTS)
def test_arrivals_vs_analytic(runs, variant):
    # jobs/lamb_hybrid.toml on 2 ranks, 26 zones per lambda_S. 2 % bar on arrival times
    # (as tests/test_lamb_grid.py): lag of the record behind the analytic Lamb solution
    # in a window around each arrival, relative to the travel time; the velocities at
    # their half-step times (speed_accuracy.velocity_times). Surface: Rayleigh (v_y and
    # v_x) at 5 and 10 cm on both sides - measured +1.0 % (grid side) and -0.3 % (MCA
    # side): the two discretisations' dispersion, ~ (h/lambda)^2 - and P at 10 cm (2
    # periods ahead of the Rayleigh pulse): +0.2 / +0.3 %. Body waves: P and S speeds from
    # the delay between the 45-degree ray sensors at 8 and 10 cm (P and S 1.4 periods
    # apart there), each side: P +1.0 / +1.1 % (the 2D near-field tail still changes the
    # pulse between 3 and 4 lambda_S), S -0.0 / +0.5 %.
    out, ds = runs(_key(variant, "hyb"))
    at = _read_at(out)
    t = sa.velocity_times(ds.time.values)
    dt = 0.25 * (t[2] - t[1])
    chk = _Checks(variant)
    for side, sgn in (("L", -1), ("R", 1)):
        for x0 in (0.05, 0.10):
            name = f"{side}{x0 * 1e3:.0f}"
            x = abs(at[name][0])
            vx_a, vy_a = sa.analytic_surface(t, sgn * x, H1)
            checks = [("Rayleigh", sa.CR, "vy", vy_a, 1.0),
                      ("Rayleigh (vx)", sa.CR, "vx", vx_a, 1.0)]
            if x0 == 0.10:
                checks.append(("P", sa.CP, "vy", vy_a, 0.8))
            for wave, c, comp, ana, half in checks:
                err = sa.arrival_error(t, _rec(ds, name, comp), ana, x, c, half / sa.F0)
                chk.add(f"{wave} at {name}", err, abs(err) < 0.02, f"arrival {err:+.2%}")
        vx = np.stack([_rec(ds, f"ray{side}{r}", "vx") for r in (80, 100)], axis=1)
        vy = np.stack([_rec(ds, f"ray{side}{r}", "vy") for r in (80, 100)], axis=1)
        # ray direction e_r = (sgn cos 45, -sin 45), e_t perpendicular
        vr = (sgn * vx - vy) / math.sqrt(2)
        vt = (sgn * vy + vx) / math.sqrt(2)
        r1, r2 = (math.hypot(*at[f"ray{side}{r}"]) for r in (80, 100))
        for wave, rec, c in (("P", vr, sa.CP), ("S", vt, sa.CS)):
            cm = _apparent_speed(t, rec[:, 0], rec[:, 1], r1, r2, c, sa.DELAY,
                                 0.7 / sa.F0, dt)
            chk.add(f"{wave} on ray {side}", cm, abs(cm / c - 1) < 0.02,
                    f"{cm:.1f} m/s ({cm / c - 1:+.2%} of {c:.1f})")
    chk.done()


@pytest.mark.mpi
@pytest.mark.parametrize("variant", ALL_VARIANTS)
def test_transmitted_rayleigh_arrives_on_time(runs, variant):
    # source 2 cm into one region: the receivers on the other side see the Rayleigh pulse
    # that crossed the interface (3 cm and 8 cm beyond it), on time within 2 %
    chk = _Checks(variant)
    for job, side, sgn, c0 in (("src_grid", "R", 1, -S0), ("src_mca", "L", -1, S0)):
        key = _key(variant, job)
        out, ds = runs(key)
        at = _read_at(out)
        t = sa.velocity_times(ds.time.values)
        for x0 in (0.05, 0.10):
            name = f"{side}{x0 * 1e3:.0f}"
            x = abs(at[name][0] - c0)
            vx_a, vy_a = sa.analytic_surface(t, sgn * x, H1)
            for comp, ana in (("vy", vy_a), ("vx", vx_a)):
                err = sa.arrival_error(t, _rec(ds, name, comp), ana, x, sa.CR, 1.0 / sa.F0)
                chk.add(f"{job} {name} {comp}", err, abs(err) < 0.02,
                        f"transmitted Rayleigh {err:+.2%}")
    chk.done()


@pytest.mark.mpi
@pytest.mark.parametrize("variant", ALL_VARIANTS)
def test_head_wave(runs, variant):
    # The head (conical, von Schmidt) wave: the S wave shed by the P wave gliding along
    # the free surface, leaving it at the critical angle theta_c = asin(c_s/c_p) = 32.3
    # degrees. At depth z = 3 cm and x = 12, 14 cm it arrives at
    # t_h = delay + x/c_p + z sqrt(1/c_s^2 - 1/c_p^2), 7 us after the direct P and 8-13 us
    # before the direct S, and is an SV wave: linearly polarised along (cos theta_c,
    # sin theta_c) (away from the source and up), unlike the P (radial, -14 to -12
    # degrees) and the S (76-78 degrees). Principal direction of (v_x, v_y) in
    # t_h +- 0.3/f0: measured 30.7-31.9 degrees on both sides, minor/major axis
    # 0.05-0.07. Bars: within 3 degrees of theta_c, minor/major < 0.15.
    out, ds = runs(_key(variant, "hyb"))
    at = _read_at(out)
    t = sa.velocity_times(ds.time.values)
    theta_c = math.degrees(math.asin(sa.CS / sa.CP))
    slow = math.sqrt(1 / sa.CS ** 2 - 1 / sa.CP ** 2)
    chk = _Checks(variant)
    for x0, _ in sa.JOB_HEAD:
        for side, sgn in (("L", -1), ("R", 1)):
            name = f"head{side}{x0 * 1e3:.0f}"
            x, z = abs(at[name][0]), -at[name][1]
            t_h = sa.DELAY + x / sa.CP + z * slow
            w = np.abs(t - t_h) < 0.3 / sa.F0
            a = np.stack([sgn * _rec(ds, name, "vx")[w], _rec(ds, name, "vy")[w]], axis=1)
            _, sv, vt = np.linalg.svd(a, full_matrices=False)
            ang = math.degrees(math.atan2(vt[0, 1], vt[0, 0])) % 180.0
            chk.add(name, ang, abs(ang - theta_c) < 3.0 and sv[1] / sv[0] < 0.15,
                    f"polarised at {ang:.1f} deg (theta_c {theta_c:.1f}), minor/major "
                    f"{sv[1] / sv[0]:.3f}")
    chk.done()


# ------------------------------------------------------------------------------------------
# the coupling: mirror symmetry, secondary waves, energy
# ------------------------------------------------------------------------------------------
def _surface_asymmetry(hyb, grid, mca):
    """Per surface pair: (raw, method, coupling) asymmetry, fraction of the pair's peak.

    raw = max |v(x) - M v(-x)| of the hybrid (M: v_x odd, v_y even); method = the same
    between the pure MCA (x > 0) and the pure grid (x < 0), what two different
    discretisations give with no coupling at all; coupling = max |raw(t) - method(t)|,
    the part of the hybrid's asymmetry the coupling adds.
    """
    t = hyb.time.values
    out = {}
    for x in (50, 100):
        w = t <= sa.record_end(x * 1e-3)
        for comp, sgn in (("vx", -1.0), ("vy", 1.0)):
            hl, hr = _rec(hyb, f"L{x}", comp), _rec(hyb, f"R{x}", comp)
            gl, mr = _rec(grid, f"L{x}", comp), _rec(mca, f"R{x}", comp)
            peak = max(np.abs(hl[w]).max(), np.abs(hr[w]).max())
            a_h = hr - sgn * hl
            a_m = mr - sgn * gl
            out[(x, comp)] = (np.abs(a_h[w]).max() / peak, np.abs(a_m[w]).max() / peak,
                              np.abs(a_h - a_m)[w].max() / peak)
    return out


def _lattice(xs, ys, vx, vy, h):
    """{(i, j): (vx, vy)} on the reference lattice x = i h, y = j h (displacements << h)."""
    i = np.rint(np.ravel(xs) / h).astype(np.int64)
    j = np.rint(np.ravel(ys) / h).astype(np.int64)
    return dict(zip(zip(i.tolist(), j.tolist()), zip(np.ravel(vx), np.ravel(vy))))


def _snapshot_fields(out_dir, h, src_x=0.0):
    """Per snapshot: (grid nodes, automata) lattices (see :func:`_lattice`), x - src_x."""
    import glob

    import xarray as xr
    res = []
    for f in sorted(glob.glob(os.path.join(out_dir, "snapshots", "snap_*.nc"))):
        with xr.open_dataset(f) as s:
            g = _lattice(s.grid0_x.values - src_x, s.grid0_y.values, s.grid0_vx.values,
                         s.grid0_vy.values, h)
            a = _lattice(s.mca_x.values - src_x, s.mca_y.values, s.mca_vx.values,
                         s.mca_vy.values, h)
            res.append((float(s.attrs["time"]), g, a))
    return res


@pytest.mark.mpi
def test_hybrid_halves_match_pure_methods(runs):
    # The mirror symmetry of the symmetric job (v_x odd, v_y even about x = 0). Grid and
    # MCA have different dispersion (at 26 zones per lambda_S the grid's Rayleigh pulse
    # is ~1.0 % late, the MCA's ~0.3 % early), so even a perfect coupling leaves the
    # hybrid's surface records 26-48 % of their peak away from mirror symmetry: the pure
    # MCA and the mirrored pure grid differ by as much (28-49 %, the "method" asymmetry).
    # What the coupling must not add: the hybrid's left half equals the pure grid, its
    # right half the pure MCA, and its asymmetry equals the method asymmetry, within bars
    # that fall at second order with h. Measured (26 / 13 zones per lambda_S): left half
    # 1.0-1.1 % / 3.6-4.6 %, right half 2.2-2.3 % / 9.8-10.9 %, coupling asymmetry
    # 2.6-3.0 % / 8.0-10.6 % of the peak, ~3.3x per doubling: below the 2 % from
    # ~32 zones per lambda_S on (0.5 mm: tools/speed_accuracy.py). Bars at 1 mm: 2 %
    # (left), 3 % (right), 4 % (coupling asymmetry); the coupling asymmetry must fall
    # > 2.8x from 2 mm to 1 mm (first order would give 2).
    _, hyb1 = runs("hyb1")
    _, g1 = runs("grid1")
    _, m1 = runs("mca1")
    _, hyb2 = runs("hyb2")
    _, g2 = runs("grid2")
    _, m2 = runs("mca2")
    assert np.array_equal(hyb1.time.values, g1.time.values)
    assert np.array_equal(hyb1.time.values, m1.time.values)
    t = hyb1.time.values
    for x in (50, 100):
        w = t <= sa.record_end(x * 1e-3)
        for comp in ("vx", "vy"):
            for side, ref, bar in (("L", g1, 0.02), ("R", m1, 0.03)):
                a, b = _rec(hyb1, f"{side}{x}", comp), _rec(ref, f"{side}{x}", comp)
                err = np.abs(a - b)[w].max() / np.abs(b[w]).max()
                assert err < bar, f"{side}{x} {comp}: hybrid vs pure {err:.2%}"
    a1 = _surface_asymmetry(hyb1, g1, m1)
    a2 = _surface_asymmetry(hyb2, g2, m2)
    for k, (raw, meth, cpl) in a1.items():
        assert cpl < 0.04, \
            f"{k}: coupling asymmetry {cpl:.2%} (raw {raw:.1%}, methods {meth:.1%})"
        assert a2[k][2] / cpl > 2.8, f"{k}: coupling asymmetry {a2[k][2]:.2%} -> {cpl:.2%}"


@pytest.mark.mpi
def test_snapshot_mirror_symmetry(runs):
    # The same on the whole field at the snapshot times (2, 3, 4 x 1e-5 s): hybrid field
    # at (x, y), x > 0 (automata) against the mirrored one at (-x, y) (grid nodes), minus
    # the same between the pure MCA and the pure grid; fraction of the peak |v| of the
    # snapshot. Measured: coupling asymmetry 2.9-3.0 % (raw 14 / 26 / 40 %, methods
    # 17 / 29 / 42 %; the hybrid's automata vs the pure MCA 2.0-2.1 %, its grid vs the
    # pure grid 1.1 %). Bar 4 % at 1 mm, as for the surface records.
    out_h, _ = runs("hyb1")
    out_g, _ = runs("grid1")
    out_m, _ = runs("mca1")
    sh, sg, sm = (_snapshot_fields(o, H1) for o in (out_h, out_g, out_m))
    assert len(sh) == len(sa.JOB_SNAPSHOTS) == len(sg) == len(sm)
    for (t, hg, ha), (tg, gg, _), (tm, _, ma) in zip(sh, sg, sm):
        assert t == tg == tm
        keys = [k for k in ha if k[0] > 0 and (-k[0], k[1]) in hg and k in ma
                and (-k[0], k[1]) in gg]
        assert len(keys) > 0.9 * len([k for k in ha if k[0] > 0])
        hr = np.array([ha[k] for k in keys])
        hl = np.array([hg[(-k[0], k[1])] for k in keys])
        mr = np.array([ma[k] for k in keys])
        gl = np.array([gg[(-k[0], k[1])] for k in keys])
        mirror = np.array([-1.0, 1.0])
        a_h = hr - mirror * hl
        a_m = mr - mirror * gl
        peak = max(np.abs(hr).max(), np.abs(hl).max())
        raw = np.abs(a_h).max() / peak
        cpl = np.abs(a_h - a_m).max() / peak
        assert cpl < 0.04, f"t = {t:.2e} s: coupling asymmetry {cpl:.2%} (raw {raw:.1%})"


def _secondary(hyb, ref, names, window):
    """max |v_hyb - v_ref| / amplitude over the records ``names`` in their windows."""
    t = hyb.time.values
    assert np.array_equal(t, ref.time.values)
    out = {}
    for nm in names:
        dv = np.hypot(_rec(hyb, nm, "vx") - _rec(ref, nm, "vx"),
                      _rec(hyb, nm, "vy") - _rec(ref, nm, "vy"))
        vref = np.hypot(_rec(ref, nm, "vx"), _rec(ref, nm, "vy"))
        w, amp = window(nm, t, vref)
        out[nm] = dv[w].max() / amp
    return out


@pytest.mark.mpi
@pytest.mark.parametrize("variant", ALL_VARIANTS)
def test_no_secondary_waves_from_interface(runs, variant):
    # Source 2 cm into the grid (MCA), receivers on the far side from the interface, in
    # the grid (MCA): the pure grid (MCA) of the same lattice and step is the exact
    # reference there until a wave from the interface arrives, so hybrid - pure is what
    # the interface sends back. Bars (issue: < 1 % of the direct P), each secondary wave
    # against the wave that produces it:
    #   surface receivers at 5 and 10 cm, body-wave window (from t = 0 until the
    #   interface's Rayleigh echo can arrive, t < delay + (x + 2 s0)/c_R - 1/f0, and
    #   the record end): < 1 % of the direct P there (max |v| in +-0.8/f0 around x/c_p);
    #   ray sensors at 8 and 10 cm (no Rayleigh there), whole record: < 1 % of direct P;
    #   the Rayleigh echo of the interface at the surface receivers: < 1 % of the direct
    #   Rayleigh pulse (max |v|).
    # Measured at 26 zones per lambda_S (source in the grid / in the MCA): body windows
    # 0.06-0.19 % / 0.04-0.12 %, rays 0.37-0.46 % / 0.45-0.53 %, Rayleigh echo
    # 0.29-0.72 % / 0.72-0.76 % - about 4x less than at 13 zones (R ~ (kh)^2, as for plane
    # waves, docs/theory.md#interface-reflection). Measured against the surface direct P instead, the Rayleigh
    # echo is 1.3-6.9 % (the surface P is 10x weaker than the Rayleigh pulse). Before the
    # first possible echo (P to the interface and back) the records agree to 1e-7 of the
    # peak; bar 1e-4 (the explicit schemes' numerical precursors).
    chk = _Checks(variant)
    for job, ref_job, side in (("src_grid", "grid", "L"), ("src_mca", "mca", "R")):
        key = _key(variant, job)
        _, hyb = runs(key)
        _, ref = runs(_key(variant, ref_job))

        def body(nm, t, vref):
            if nm.startswith("ray"):
                r = float(nm[4:]) * 1e-3
                wp = np.abs(t - sa.DELAY - r / sa.CP) < 0.8 / sa.F0
                return t <= t[-1], vref[wp].max()
            x = float(nm[1:]) * 1e-3
            wp = np.abs(t - sa.DELAY - x / sa.CP) < 0.8 / sa.F0
            t_echo_r = sa.DELAY + (x + 2 * S0) / sa.CR - 1.0 / sa.F0
            return t < min(t_echo_r, sa.record_end(x)), vref[wp].max()

        def rayleigh_echo(nm, t, vref):
            x = float(nm[1:]) * 1e-3
            t_echo_r = sa.DELAY + (x + 2 * S0) / sa.CR - 1.0 / sa.F0
            return t >= t_echo_r, vref.max()

        def precursor(nm, t, vref):
            if nm.startswith("ray"):
                q = float(nm[4:]) * 1e-3 / math.sqrt(2)
                d = math.hypot(q + 2 * S0, q)
            else:
                d = float(nm[1:]) * 1e-3 + 2 * S0
            return t < sa.DELAY - 1.2 / sa.F0 + d / sa.CP, vref.max()

        surf = [f"{side}50", f"{side}100"]
        rays = [f"ray{side}80", f"ray{side}100"]
        for what, names, fn, bar in (("body waves", surf + rays, body, 0.01),
                                     ("Rayleigh echo", surf, rayleigh_echo, 0.01),
                                     ("before any echo", surf + rays, precursor, 1e-4)):
            for nm, v in _secondary(hyb, ref, names, fn).items():
                chk.add(f"{job} {nm} {what}", v, v < bar, f"{v:.3%} (bar {bar:.2%})")
    chk.done()


@pytest.mark.mpi
@pytest.mark.parametrize("variant", ALL_VARIANTS)
def test_hybrid_energy_is_the_source_work(runs, variant):
    # elastic, no artificial viscosity: kinetic + internal energy at the end equals the
    # work of the load. The balance as the engine measures it (leapfrog kinetic energy at
    # the half step) is off by O((omega dt)^2): +5e-4 (grid) and +8e-4 (MCA) at 1 mm in
    # the pure runs, +4e-3 / +1.5e-3 at 2 mm, falling with h. The hybrid must lie within
    # that: |E/W - 1| < 2e-3 and no more than 2e-4 above the larger of the pure ones (the
    # coupling creates no energy).
    import json

    def balance(key):
        out, _ = runs(key)
        with open(os.path.join(out, "summary.json")) as f:
            s = json.load(f)
        w = s["external_work"]
        assert w > 0
        return (s["kinetic_energy"] + s["internal_energy"]) / w - 1.0

    pure = max(balance(_key(variant, "grid")), balance(_key(variant, "mca")))
    chk = _Checks(variant)
    for job in ("hyb", "src_grid", "src_mca"):
        b = balance(_key(variant, job))
        chk.add(f"{job} E/W - 1", b, abs(b) < 2e-3 and b < pure + 2e-4,
                f"{b:+.2e} (pure runs {pure:+.2e})")
    chk.done()


# ------------------------------------------------------------------------------------------
# convergence to the analytic solution
# ------------------------------------------------------------------------------------------
@pytest.mark.mpi
def test_convergence_to_analytic(runs):
    # Surface v_y at +-5 and +-10 cm against the analytic solution at 13 and 26 zones per
    # lambda_S (h = 2, 1 mm): pure grid, pure MCA (the hybrid's lattice) and the hybrid.
    # Measures (tools/speed_accuracy.py): whole-record relative L2 (dominated by the
    # dispersive Rayleigh pulse), L2 before the Rayleigh pulse, Rayleigh arrival-time
    # error at 10 cm. Second order divides them by 4 per doubling. Measured, 2 -> 1 mm,
    # grid / MCA / hybrid: whole record 107 -> 33 % (x3.2) / 23 -> 11 % (x2.1) /
    # 74 -> 24 % (x3.1); pre-Rayleigh 17.6 -> 5.1 % (x3.4) / 18.2 -> 4.8 % (x3.8) /
    # 18.0 -> 4.9 % (x3.7); Rayleigh time +3.9 -> +1.0 % (x3.7) / -0.75 -> -0.34 % (x2.2)
    # / +1.6 -> +0.35 % (x4.6). The MCA's Rayleigh speed is still pre-asymptotic here
    # (x3.3 from 1 to 0.5 mm). Bars: pre-Rayleigh error falls > 3x (p > 1.6) for all;
    # whole record and Rayleigh time > 3x for grid and hybrid, > 1.8x for the MCA (p >
    # 0.85); at 1 mm: whole record < 40 %, pre-Rayleigh < 7 %, Rayleigh time < 1.5 %.
    # The whole-record L2 reaches 5 % only at ~50 (MCA), ~60 (hybrid), ~100 (grid) zones
    # per lambda_S (docs/theory.md#lamb-problem, the resolution study).
    res = {}
    for kind in ("grid", "mca", "hyb"):
        for h, tag in ((H2, "2"), (H1, "1")):
            _, ds = runs(kind + tag)
            res[kind, h] = sa.misfits(sa.velocity_times(ds.time.values),
                                      sa.surface_records(ds), h)
    for kind in ("grid", "mca", "hyb"):
        a, b = res[kind, H2], res[kind, H1]
        assert b["l2"] < 0.40 and b["l2_pre"] < 0.07 and abs(b["dt_rayleigh"]) < 0.015, \
            (kind, b)
        fast = 1.8 if kind == "mca" else 3.0
        assert a["l2_pre"] / b["l2_pre"] > 3.0, (kind, a["l2_pre"], b["l2_pre"])
        assert a["l2"] / b["l2"] > fast, (kind, a["l2"], b["l2"])
        assert abs(a["dt_rayleigh"] / b["dt_rayleigh"]) > fast, \
            (kind, a["dt_rayleigh"], b["dt_rayleigh"])
