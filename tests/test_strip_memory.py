"""Each rank holds only its strip: the memory a rank allocates while the job is assembled,
on 1, 2 and 3 ranks.

The measure is what tracemalloc sees (every numpy array and Python object allocated by the
builders; numba's own allocations inside kernels are not traced, the builders do not use
them for job-sized data). A tiny job is assembled first in the same processes, so the
kernels' loading is not counted. If set-up on P ranks allocates only the rank's strip (plus
ghosts, tables of the strip, and the decomposition's per-column costs), the peak of every
rank is about peak(1 rank) / P; a builder that builds anything of the size of the whole job
on every rank (and cuts its strip out afterwards) puts the peak near peak(1 rank) instead.

The same measure is taken while the assembled model writes a snapshot (rank 0 writes what
the ranks bring it in ranges of io.snapshots.CHUNK rows, set to 1024 here, far below the
jobs' sizes: gathering the job on rank 0 would put rank 0's peak near the 1-rank peak), on
the hybrid job and a friction job (a contact surface, the friction monitor: its side and
anchor are fields of the automata, not tables by gid: at 2 bytes per automaton the peak
could not tell such tables from the strip's arrays, so the monitor is checked directly).
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from helpers import MPI_TIMEOUT, ROOT, mpiexec

pytestmark = pytest.mark.mpi

sys.path.insert(0, os.path.join(ROOT, "tools"))
from bench_scale import job_text  # noqa: E402

WORKER = textwrap.dedent("""
    import json, os, sys, tracemalloc
    import numpy as np
    import hpc_mca.io.snapshots as snapshots
    from hpc_mca.parallel.comm import init
    from hpc_mca.config import load_job
    from hpc_mca.engine.runner import Runner
    from hpc_mca.scenes.assemble import assemble
    snapshots.CHUNK = 1024
    world = init()
    out_dir, paths = sys.argv[1], sys.argv[2:]
    out = {}
    for path in paths:
        job = load_job(path)
        world.barrier()
        tracemalloc.start()
        model = assemble(job, world)
        out[path] = tracemalloc.get_traced_memory()[1]      # peak, bytes
        tracemalloc.stop()
        run_dir = os.path.join(out_dir, os.path.basename(path)[:-len(".toml")])
        os.makedirs(run_dir, exist_ok=True)
        world.barrier()
        runner = Runner(model, out_dir=run_dir, log=lambda *a, **k: None)
        world.barrier()
        tracemalloc.start()
        runner.save_snapshot()
        out["snapshot " + path] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        fr = model.friction
        if fr is not None:                  # the largest array the monitor holds itself
            out["monitor " + path] = max([v.size for v in vars(fr).values()
                                          if isinstance(v, np.ndarray)] + [0])
        model.release()
        del model, runner
    rows = world.allgather(out)
    if world.rank == 0:
        print("RESULT " + json.dumps(rows))
""")


def friction_text(k):
    """The default friction job (hpc_mca/jobs/default.toml) k times as wide: 40 k columns of
    automata (6 rows) between grid bodies of 40 k x 30 zones."""
    with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
        text = f.read()
    assert text.count("x = [0.0, 1.0e-7]") == 3
    return text.replace("x = [0.0, 1.0e-7]", f"x = [0.0, {k * 1e-7!r}]")

# 1.2: the strips are cut at equal cost, not equal size, and a rank holds ghost columns or
# a ghost layer and the tables of its strip (measured for the grid job: P x peak(P) =
# 1.00 peak(1) on 2 and 3 ranks); + 2 MiB: per-rank tables that do not shrink with P
# (decomposition costs per column, coupling, boundary and sensor tables: one row or column
# of the job) at these sizes. The hybrid job with the builder that built the whole automata
# system on every rank: P x peak(P) = 1.4 peak(1) on 3 ranks, over the bar; with the
# per-strip builder (scenes/strip_automata.py) see HANDOFF / docs/performance.md
FACTOR, SLACK = 1.2, 2 * 2 ** 20


@pytest.fixture(scope="module")
def peaks(tmp_path_factory):
    work = tmp_path_factory.mktemp("strip_memory")
    files = {"tiny": job_text(100, 100), "grid": job_text(150_000, 0),
             "hybrid": job_text(40_000, 40_000), "friction": friction_text(40)}
    paths = {}
    for name, text in files.items():
        paths[name] = str(work / f"{name}.toml")
        with open(paths[name], "w") as f:
            f.write(text)
    worker = work / "worker.py"
    worker.write_text(WORKER)
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    result = {}
    for ranks in (1, 2, 3):
        cmd = [mpiexec(), "-n", str(ranks), sys.executable, str(worker),
               str(work / f"out{ranks}"), paths["tiny"], paths["grid"], paths["hybrid"],
               paths["friction"]]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env,
                              timeout=MPI_TIMEOUT)
        assert proc.returncode == 0, proc.stderr[-3000:]
        line = next(l for l in proc.stdout.splitlines() if l.startswith("RESULT "))
        rows = json.loads(line[len("RESULT "):])
        result[ranks] = {name: [r[paths[name]] for r in rows] for name in ("grid", "hybrid")}
        for name in ("hybrid", "friction"):
            result[ranks]["snapshot " + name] = [r["snapshot " + paths[name]] for r in rows]
        result[ranks]["monitor"] = [r["monitor " + paths["friction"]] for r in rows]
    return result


@pytest.mark.parametrize("ranks", [2, 3])
def test_grid_setup_holds_only_the_strip(peaks, ranks):
    one = peaks[1]["grid"][0]
    bar = FACTOR * one / ranks + SLACK
    worst = max(peaks[ranks]["grid"])
    assert worst <= bar, (f"grid set-up on {ranks} ranks: a rank allocated "
                          f"{worst / 2**20:.1f} MiB, bar {bar / 2**20:.1f} MiB "
                          f"(1 rank: {one / 2**20:.1f} MiB)")


@pytest.mark.parametrize("ranks", [2, 3])
def test_automata_setup_holds_only_the_strip(peaks, ranks):
    one = peaks[1]["hybrid"][0]
    bar = FACTOR * one / ranks + SLACK
    worst = max(peaks[ranks]["hybrid"])
    assert worst <= bar, (f"automata set-up on {ranks} ranks: a rank allocated "
                          f"{worst / 2**20:.1f} MiB, bar {bar / 2**20:.1f} MiB "
                          f"(1 rank: {one / 2**20:.1f} MiB)")


@pytest.mark.parametrize("ranks", [2, 3])
@pytest.mark.parametrize("job", ["hybrid", "friction"])
def test_snapshot_holds_only_the_strip(peaks, ranks, job):
    # rank 0 writes: it must hold its strip and one range of rows, not the job
    one = peaks[1]["snapshot " + job][0]
    bar = FACTOR * one / ranks + SLACK
    worst = max(peaks[ranks]["snapshot " + job])
    assert worst <= bar, (f"{job} snapshot on {ranks} ranks: a rank allocated "
                          f"{worst / 2**20:.1f} MiB, bar {bar / 2**20:.1f} MiB "
                          f"(1 rank: {one / 2**20:.1f} MiB)")


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_friction_monitor_holds_no_table_of_the_job(peaks, ranks):
    # side and anchor are fields of the automata (they migrate with them); the monitor
    # itself holds no array (it held two tables by gid, one byte per automaton of the job)
    assert peaks[ranks]["monitor"] == [0] * ranks
