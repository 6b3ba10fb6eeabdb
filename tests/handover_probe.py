"""Run a job under mpiexec and report the column hand-overs and the set-up calls they made.

    mpiexec -n 2 python tests/handover_probe.py JOB.toml [--hysteresis H]

Used by tests/test_grid_handover.py. After the model is built, the set-up functions that a
hand-over must not run again are wrapped with counters (where their callers look them up):
the scene assembly, the reference state of a grid part, the node masses and start-up corner
forces, the solver's set-up.
Prints one JSON line on rank 0: the run's statistics (as in summary.json), the hand-overs
(each one counted once) and the set-up calls summed over ranks. ``--hysteresis`` replaces
``hpc_mca.grid.solver.HANDOVER_HYSTERESIS`` (in zones) for the run. ``--check-flag`` (with
``HPC_MCA_STAGED=1``) also records, at every hand-over check, the step's flag
(engine.stages.columns_may_move, through Stepper._may_follow) against the exact local
decision (GridSolver.handover_counts): "flag" {checks, flagged, moving, missed}.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hpc_mca.config import load_job  # noqa: E402
from hpc_mca.engine.progress import Progress  # noqa: E402
from hpc_mca.engine.simulation import Simulation  # noqa: E402
from hpc_mca.grid import part as grid_part  # noqa: E402
from hpc_mca.grid import solver as grid_solver  # noqa: E402
from hpc_mca.parallel.comm import init  # noqa: E402
from hpc_mca.scenes import assemble as scene_assemble  # noqa: E402

COUNTS = {}


def _counted(owner, name):
    """Replace owner.name by a wrapper counting its calls in COUNTS[name]."""
    fn = getattr(owner, name)
    COUNTS[name] = 0

    def wrapper(*args, **kwargs):
        COUNTS[name] += 1
        return fn(*args, **kwargs)
    setattr(owner, name, wrapper)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("job")
    ap.add_argument("--hysteresis", type=float)
    ap.add_argument("--check-flag", action="store_true")
    args = ap.parse_args()
    if args.hysteresis is not None:
        grid_solver.HANDOVER_HYSTERESIS = args.hysteresis
    world = init()
    sim = Simulation(load_job(args.job), world, log=lambda *a: None)
    for owner, name in ((scene_assemble, "_assemble"),
                        (grid_part.GridPart, "fill_reference_state"),
                        (grid_part.GridPart, "refresh_derived"),
                        (grid_solver, "node_mass_kernel"), (grid_solver, "zone_forces_kernel"),
                        (grid_solver.GridSolver, "finish_setup")):
        _counted(owner, name)
    flag = {"checks": 0, "flagged": 0, "moving": 0, "missed": 0}
    if args.check_flag:
        _check_flag(flag)
    stats = sim.run(progress=Progress(1, enabled=False))
    flag = {k: int(world.sum_array([v])[0]) for k, v in flag.items()}
    calls = {k: int(world.sum_array([v])[0]) for k, v in sorted(COUNTS.items())}
    handovers = -int(world.min_array([-sim.grid.handovers])[0])   # every rank takes part
    if world.rank == 0:
        print(json.dumps({"stats": stats, "handovers": handovers, "setup_calls": calls,
                          "flag": flag}))


def _check_flag(flag):
    """Wrap Stepper._may_follow: count its answers against the exact local decision."""
    from hpc_mca.engine import stages
    from hpc_mca.engine.stepper import Stepper
    orig = Stepper._may_follow

    def checked(self, clk):
        out = orig(self, clk)
        m = self.m
        if (int(clk[stages.C_STEP]) + 1) % m.follow_interval == 0:
            moving = any(a or b for a, b in m.grid.handover_counts())
            flag["checks"] += 1
            flag["flagged"] += int(out)
            flag["moving"] += int(moving)
            flag["missed"] += int(moving and not out)
        return out
    Stepper._may_follow = checked


if __name__ == "__main__":
    main()
