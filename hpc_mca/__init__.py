"""hpc_mca: 2D plane-strain hybrid Wilkins grid / movable cellular automata solver.

Importing the package does not start MPI; only :mod:`hpc_mca.parallel` imports mpi4py.
"""
__version__ = "0.2.0.dev0"
