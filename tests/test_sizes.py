"""Job sizes and memory before anything is built (hpc_mca.config.sizes).

* the counts of zones, nodes, automata and linked pairs equal those of the real builders
  (scenes.build.grid_parts, mca_global_system) exactly, on every shipped job and on small
  jobs of every packing, periodic or not, free or coupled to a grid;
* the neighbour-list estimate is checked against a real contact search;
* the memory estimate is checked against the measured peak of real runs;
* absurd sizes are refused with one line, without allocating: proved under an address-space
  limit (RLIMIT_AS) that the real builder cannot live with.
"""
import glob
import math
import os
import subprocess
import sys
import textwrap

import pytest

from helpers import ROOT

from hpc_mca.config import JobError, load_job, parse_job
from hpc_mca.config.sizes import (MAX_STEPS, available_memory, check_fits, count,
                                  estimate_memory, format_bytes)

SHIPPED = sorted(glob.glob(os.path.join(ROOT, "jobs", "*.toml"))) + \
    [os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")]
MAT = '[[materials]]\nname = "s"\ndensity = 7800.0\nyoung = 210e9\npoisson = 0.3\n'


def job_of(blocks, periodic=False, extra=""):
    """A job of the given blocks (kind, x, y, cell, packing), steel, one step."""
    text = (f"[time]\nsteps = 1\ncourant = 0.5\n[domain]\nperiodic_x = "
            f"{str(periodic).lower()}\n{MAT}{extra}")
    for kind, x, y, cell, packing in blocks:
        text += (f'[[blocks]]\nkind = "{kind}"\nmaterial = "s"\nx = {list(x)}\ny = {list(y)}\n'
                 f"cell = {cell}\n")
        if packing:
            text += f'packing = "{packing}"\n'
    return parse_job(text)


def built(job):
    """(zones, nodes, automata, linked pairs) of the real builders."""
    from hpc_mca.scenes.build import grid_parts, mca_global_system

    parts = grid_parts(job)
    system, _ = mca_global_system(job, parts)
    return (sum(g.nxz * g.ny for g in parts), sum(g.n_node_cols * (g.ny + 1) for g in parts),
            system.n if system else 0, system.npairs if system else 0)


def counted(job):
    s = count(job)
    return s.zones, s.nodes, s.automata, s.pairs


@pytest.mark.parametrize("path", SHIPPED, ids=os.path.basename)
def test_counts_of_shipped_jobs_equal_the_builders(path):
    job = load_job(path)
    assert counted(job) == built(job)


FREE = [([("mca", (0, nx * 1.0), (0, ny * 1.0), 1.0, pk)], per)
        for pk in ("square", "hex_x", "hex_y") for nx, ny in ((7, 5), (8, 6), (3, 2), (1, 1), (2, 9))
        for per in (False, True) if not (pk == "hex_y" and per)]   # hex_y can't be periodic here
MIXED = [
    ([("grid", (0, 8.0), (0, 4.0), 1.0, None), ("mca", (0, 8.0), (4.0, 6.0), 0.5, None)], True),
    ([("grid", (0, 8.0), (0, 4.0), 1.0, None), ("mca", (0, 8.0), (4.0, 6.0), 0.5, None)], False),
    ([("grid", (0, 4.0), (0, 4.0), 1.0, None), ("mca", (4.0, 8.0), (0, 4.0), 1.0, None)], False),
    ([("grid", (0, 4.0), (0, 2.0), 1.0, None), ("grid", (4.0, 8.0), (0, 2.0), 1.0, None),
      ("grid", (0, 8.0), (2.0, 4.0), 1.0, None)], False),
    ([("mca", (0, 4.0), (0, 2.0), 0.5, "hex_y"), ("mca", (4.0, 8.0), (0, 2.0), 0.25, "square")],
     False),
    ([("grid", (0, 3.0), (0, 2.0), 1.0, None), ("mca", (3.0, 5.0), (0, 2.0), 0.5, None),
      ("grid", (5.0, 8.0), (0, 2.0), 1.0, None)], False),
]


@pytest.mark.parametrize("blocks, periodic", FREE + MIXED,
                         ids=[f"case{i}" for i in range(len(FREE) + len(MIXED))])
def test_counts_equal_the_builders(blocks, periodic):
    job = job_of(blocks, periodic)
    assert counted(job) == built(job)


@pytest.mark.parametrize("packing, skin", [("square", 0.5), ("hex_x", 0.8), ("hex_y", 0.8),
                                           ("square", 0.1)])
def test_candidate_estimate_against_a_contact_search(packing, skin):
    # the local systems search contacts: lattice sites beyond the first shell but within
    # (1 + skin) d become candidates. 20 x 20 automata: the estimate ignores the missing
    # neighbours at the block's edges, 4 sides of 20 of 400 sites: within 25 %
    from hpc_mca.mca.packing import block
    from hpc_mca.mca.system import MCASystem
    from hpc_mca.scenes.build import mca_materials

    job = job_of([("mca", (0, 20.0), (0, 20.0), 1.0, packing)], extra=f"[mca]\nskin = {skin}\n")
    est = count(job).blocks[0].candidates
    b = job.blocks[0]
    system = MCASystem(mca_materials(job), block(packing, b.x0, b.x1, b.y0, b.y1, b.cell),
                       skin=skin * b.cell, contacts=True)
    real = int((system.p["state"] == -1).sum())
    if est == 0:
        assert real == 0
    else:
        assert abs(est - real) <= 0.25 * real, (est, real)


PEAK = """
import resource, subprocess, sys
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)
"""


@pytest.mark.slow
@pytest.mark.parametrize("kind, cell", [("mca", 0.002), ("grid", 0.001)])
def test_memory_estimate_against_measured_peak(tmp_path, kind, cell):
    # a job whose state is as big as the fixed cost (1.25e5 automata / 5e5 zones), run for two
    # steps with a checkpoint at the end (the write is part of the peak). The estimate
    # leaves out allocator overhead and zero pages never touched, and rounds the fixed cost
    # up: it must lie within -20 % / +40 % of the measured peak resident memory.
    text = (f"[time]\nsteps = 2\ncourant = 0.5\n{MAT}[[blocks]]\nkind = \"{kind}\"\n"
            f"material = \"s\"\nx = [0.0, 1.0]\ny = [0.0, 0.5]\ncell = {cell}\n"
            "[checkpoint]\nevery_steps = 2\n")
    path = tmp_path / "job.toml"
    path.write_text(text)
    est = estimate_memory(parse_job(text), 1).per_rank
    res = subprocess.run([sys.executable, "-c", PEAK, sys.executable, "-m", "hpc_mca", "run",
                          str(path), "--out", str(tmp_path / "out")], capture_output=True,
                         text=True, timeout=300, env=dict(os.environ, PYTHONPATH=ROOT))
    assert res.returncode == 0, res.stderr
    peak = int(res.stdout.split()[-1])
    assert 0.8 * peak <= est <= 1.4 * peak, (format_bytes(est), format_bytes(peak))


# ------------------------------------------------------------------ check_fits
HUGE_MCA = f"""
[time]
steps = 10
courant = 0.5
{MAT}
[[blocks]]
name = "bulk"
kind = "grid"
material = "s"
x = [0.0, 1.0]
y = [0.0, 0.1]
cell = 0.01

[[blocks]]
name = "layer"
kind = "mca"
material = "s"
x = [0.0, 1.0]
y = [0.1, 1.1]
cell = 1e-6
"""


def test_absurd_memory_refused_naming_the_block():
    job = parse_job(HUGE_MCA, source="huge.toml")
    assert count(job).automata == (10**6 + 1) ** 2                 # node-centred lattice
    with pytest.raises(JobError) as err:
        check_fits(job, 4, available=(8 * 2**30, "MemAvailable"))
    msg = str(err.value)
    assert "\n" not in msg and err.value.key == "blocks[1].cell"
    assert msg.startswith("huge.toml: blocks[1].cell = 1e-06: the run needs ~")
    assert "block 'layer' (1e+12 automata and 2e+12 pairs) takes" in msg
    assert "8.0 GiB is available (MemAvailable)" in msg and "pass --force" in msg
    check_fits(job, 4, force=True, available=(8 * 2**30, "MemAvailable"))   # overridden
    check_fits(job, 4, available=(None, "unknown"))                         # nothing known


def test_memory_that_fits_passes_and_scales_with_ranks():
    job = load_job(os.path.join(ROOT, "jobs", "lamb_mca.toml"))
    one, four = estimate_memory(job, 1), estimate_memory(job, 4)
    assert four.state < one.state / 2                              # the strips share it out
    check_fits(job, 1, available=(2 * one.per_rank, "test"))
    with pytest.raises(JobError, match="for the 4 ranks on this machine"):
        check_fits(job, 4, available=(2 * four.per_rank, "test"))
    check_fits(job, 4, ranks_per_node=1, available=(2 * four.per_rank, "test"))


@pytest.mark.parametrize("replace, key, needle", [
    (("cell = 1e-6", "cell = 1e-9"), "blocks[1].cell", "more than 2**53"),
    (("cell = 0.01", "cell = 1e-10"), "blocks[0].cell", "more than 2**53"),
    (("steps = 10", "end = 1e12"), "time.end", "more than 2**52"),
    (("steps = 10", f"steps = {2**53}"), "time.steps", "more than 2**52"),
])
def test_overflowing_sizes_refused_even_with_force(replace, key, needle):
    job = parse_job(HUGE_MCA.replace(*replace), source="huge.toml")
    for force in (False, True):
        with pytest.raises(JobError) as err:
            check_fits(job, 1, force=force, available=(2**60, "test"))
        assert err.value.key == key and needle in str(err.value)
        assert "\n" not in str(err.value)


def test_available_memory_is_read():
    avail, source = available_memory()
    if not os.path.exists("/proc/meminfo"):
        pytest.skip("no /proc/meminfo")
    assert avail is not None and avail > 0 and source
    with open("/proc/meminfo") as f:
        meminfo = int(next(line for line in f if line.startswith("MemAvailable")).split()[1])
    assert avail <= meminfo * 1024 * 1.1        # 10 %: the machine's use moves meanwhile


RLIMIT = """
import resource, sys
limit = 1 << 30                                       # 1 GiB of address space
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
from hpc_mca.config import JobError, parse_job
from hpc_mca.config.sizes import check_fits
job = parse_job(open(sys.argv[1]).read(), source="huge.toml")
try:
    check_fits(job, 1, force=sys.argv[2] == "force")
except JobError as exc:
    print("JobError:", exc)
else:
    print("passed")
if sys.argv[3] == "build":                            # the real builder, same limit
    from hpc_mca.scenes.build import grid_parts, mca_global_system
    try:
        mca_global_system(job, grid_parts(job))
    except MemoryError:
        print("builder: MemoryError")
"""


@pytest.mark.parametrize("text, force, expect", [
    (HUGE_MCA, "no", "JobError: huge.toml: blocks[1].cell = 1e-06: the run needs ~"),
    (HUGE_MCA.replace("cell = 1e-6", "cell = 1e-12"), "force",
     "JobError: huge.toml: blocks[1].cell = 1e-12: block 'layer' would have 1e+24 automata"),
    (HUGE_MCA.replace("cell = 0.01", "cell = 1e-9").replace("cell = 1e-6", "cell = 1e-9"),
     "force", "JobError: huge.toml: blocks[0].cell = 1e-09: block 'bulk' would have"),
])
def test_refused_without_allocating(tmp_path, text, force, expect):
    # under a 1 GiB address-space limit, in which the real builder of the same job fails
    # with MemoryError, check_fits answers with the one-line JobError: it allocated nothing
    # job-sized
    path = tmp_path / "huge.toml"
    path.write_text(text)
    build = "build" if force == "no" else "nobuild"
    res = subprocess.run([sys.executable, "-c", RLIMIT, str(path), force, build],
                         capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=ROOT))
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith(expect), res.stdout
    if build == "build":
        assert lines[1] == "builder: MemoryError", res.stdout


def test_steps_bound_and_counts_are_exact_integers():
    job = parse_job(HUGE_MCA.replace("steps = 10", "end = 1e-3"))
    s = count(job)
    dt = 0.5 * 1e-6 / job.materials[0].cp
    assert s.dt_max == pytest.approx(dt, rel=1e-12)
    assert s.steps == math.ceil(1e-3 / dt) < MAX_STEPS
    assert isinstance(s.automata, int) and isinstance(s.pairs, int)


def test_check_describes_a_job_too_big_for_one_process_without_building_it(monkeypatch):
    # hpc-mca check --ranks P builds the job on one process; a job meant for many ranks
    # that would not fit there is described from its counts instead (nothing built)
    from hpc_mca.engine import estimate
    import hpc_mca.scenes.assemble as A
    job = load_job(os.path.join(ROOT, "jobs", "lamb_mca.toml"))
    sizes = count(job)
    one = estimate_memory(job, 1).per_rank

    def refuse(*args, **kwargs):
        raise AssertionError("assembled")

    monkeypatch.setattr(A, "assemble", refuse)
    text = estimate.describe_job(job, ranks=4, calibrate_rate=False,
                                 available=(one - 1, "test"))
    assert "not built here" in text and "available (test)" in text
    assert f"zones {sizes.zones}, automata {sizes.automata}," in text
    with pytest.raises(AssertionError, match="assembled"):      # enough memory: built
        estimate.describe_job(job, ranks=4, calibrate_rate=False, available=(one, "test"))
