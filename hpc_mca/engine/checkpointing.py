"""The job-compatibility check on restart (re-exported from :mod:`hpc_mca.config.compat`).

A checkpoint's datasets come from the parts of the model (their ``datasets()``: the grid's
``grid/p<p>/nodes``, ``zones``, ``centre``; the automata's ``mca/automata/*`` and
``mca/pairs/*``, all in global index order, so a checkpoint does not depend on the
decomposition) and its attributes from the runner (step, time, step sizes, energy
bookkeeping, sensor records, job text, code version, format version) and the parts'
``state_attrs()``. What may differ between the checkpointed job and the restarted one is
decided by :mod:`hpc_mca.config.compat`.
"""
from hpc_mca.config.compat import RestartError, check_compatible, flatten, job_differences  # noqa: F401
