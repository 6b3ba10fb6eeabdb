"""A run of a job on this rank, in one object: the model (scenes.assemble) and its runner.

``Simulation(job, world, out_dir=..., max_steps=..., restart=..., allow_change=...)`` is what
the command line, the tools and the tests build; the model's parts are ``sim.grid``,
``sim.mca`` (None without automata), ``sim.m`` (the whole Model).
"""
from hpc_mca.engine.runner import Runner, SimulationError
from hpc_mca.scenes.assemble import AssemblyError, assemble

__all__ = ["Simulation", "SimulationError", "AssemblyError"]


class Simulation(Runner):
    """assemble(job, world) + Runner(model, ...): see :class:`hpc_mca.engine.runner.Runner`."""

    def __init__(self, job, world, out_dir=None, max_steps=None, log=print, restart=None,
                 allow_change=()):
        super().__init__(assemble(job, world), out_dir=out_dir, max_steps=max_steps, log=log,
                         restart=restart, allow_change=allow_change)

    @property
    def grid(self):
        return self.m.grid

    @property
    def mca(self):
        return self.m.mca

    @property
    def geoms(self):
        return self.m.grid.geoms
