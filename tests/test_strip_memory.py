"""Each rank holds only its strip: the memory a rank allocates while the job is assembled,
on 1, 2 and 3 ranks.

The measure is what tracemalloc sees (every numpy array and Python object allocated by the
builders; numba's own allocations inside kernels are not traced, the builders do not use
them for job-sized data). A tiny job is assembled first in the same processes, so the
kernels' loading is not counted. If set-up on P ranks allocates only the rank's strip (plus
ghosts, tables of the strip, and the decomposition's per-column costs), the peak of every
rank is about peak(1 rank) / P; a builder that builds anything of the size of the whole job
on every rank (and cuts its strip out afterwards) puts the peak near peak(1 rank) instead.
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
    import json, sys, tracemalloc
    from hpc_mca.parallel.comm import init
    from hpc_mca.config import load_job
    from hpc_mca.scenes.assemble import assemble
    world = init()
    out = {}
    for path in sys.argv[1:]:
        job = load_job(path)
        world.barrier()
        tracemalloc.start()
        model = assemble(job, world)
        out[path] = tracemalloc.get_traced_memory()[1]      # peak, bytes
        tracemalloc.stop()
        model.release()
        del model
    rows = world.allgather(out)
    if world.rank == 0:
        print("RESULT " + json.dumps(rows))
""")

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
             "hybrid": job_text(40_000, 40_000)}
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
               paths["tiny"], paths["grid"], paths["hybrid"]]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env,
                              timeout=MPI_TIMEOUT)
        assert proc.returncode == 0, proc.stderr[-3000:]
        line = next(l for l in proc.stdout.splitlines() if l.startswith("RESULT "))
        rows = json.loads(line[len("RESULT "):])
        result[ranks] = {name: [r[paths[name]] for r in rows] for name in ("grid", "hybrid")}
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
