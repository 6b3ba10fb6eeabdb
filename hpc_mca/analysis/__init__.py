"""analysis: reading runs (xarray) and reference solutions (analytic Lamb problem)."""
from hpc_mca.analysis.run import Run, open_run

__all__ = ["Run", "open_run"]
