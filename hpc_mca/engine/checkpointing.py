"""The job-compatibility check on restart.

A checkpoint's datasets come from the parts of the model (their ``datasets()``: the grid's
``grid/p<p>/nodes``, ``zones``, ``centre``; the automata's ``mca/automata/*`` and
``mca/pairs/*``, all in global index order, so a checkpoint does not depend on the
decomposition) and its attributes from the runner (step, time, step sizes, energy
bookkeeping, sensor records, job text, code version, format version) and the parts'
``state_attrs()``. What may differ between the checkpointed job and the restarted one is
decided here.
"""
import tomllib


class RestartError(RuntimeError):
    """A checkpoint that cannot be used for this job (one-line message)."""


def flatten(d, prefix=""):
    """{'a': {'b': 1}} -> {'a.b': 1}; arrays of tables get [i] indices."""
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else k))
    elif isinstance(d, list) and d and all(isinstance(v, dict) for v in d):
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix] = d
    return out


def job_differences(old_text, new_text):
    """Key paths whose value differs between two job texts (sorted)."""
    a = flatten(tomllib.loads(old_text))
    b = flatten(tomllib.loads(new_text))
    return sorted(k for k in set(a) | set(b) if a.get(k, None) != b.get(k, None))


def check_compatible(path, old_text, new_text, allowed):
    """Raise RestartError unless every changed key starts with one of ``allowed``."""
    changed = job_differences(old_text, new_text)
    refused = [k for k in changed
               if not any(k == a or k.startswith(a + ".") or k.startswith(a + "[")
                          for a in allowed)]
    if refused:
        shown = ", ".join(refused[:4]) + (" ..." if len(refused) > 4 else "")
        raise RestartError(
            f"{path}: the job differs from the checkpointed one in {shown}; restart refused "
            f"(pass --allow-change KEY for each key that may change, e.g. --allow-change "
            f"time.end)")
    return changed
