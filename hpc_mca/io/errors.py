"""The one exception of the output writers: a file that could not be written.

:class:`OutputError` is an :class:`OSError` (``errno``, ``strerror``, ``filename`` set) whose
``str()`` is one line naming the file, what was being written and the errno, e.g.::

    output/friction/sensors.nc: cannot write sensor records: No space left on device
    (errno 28 ENOSPC); the file keeps its first 40960 samples

The engine catches it to stop the run cleanly (keeping the last checkpoint); the file left
behind is one that :meth:`hpc_mca.io.sensors.SensorWriter.resume` can cut back and continue.
"""
import errno as _errno
import os

__all__ = ["OutputError", "output_error"]


class OutputError(OSError):
    """A write of an output file failed (disk full, quota, I/O error).

    ``str(exc)`` is one line: ``"<file>: cannot <what>: <strerror> (errno N NAME)[; note]"``.
    """

    def __init__(self, errno, strerror, filename, what, note=""):
        super().__init__(errno, strerror, filename)
        self.what = what
        self.note = note

    def __str__(self):
        name = _errno.errorcode.get(self.errno, "?")
        text = f"{self.filename}: cannot {self.what}: {self.strerror} (errno {self.errno} {name})"
        return text + (f"; {self.note}" if self.note else "")


def _guess_errno(path):
    """errno of a failed write that the library did not report (netCDF/HDF5 raise a bare
    RuntimeError "NetCDF: HDF error"): ENOSPC when the file system of ``path`` has no
    free block left, EIO otherwise."""
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)) or ".")
    except OSError:
        return _errno.EIO
    # a few blocks may remain that a chunked HDF5 write could not use
    return _errno.ENOSPC if st.f_bavail * st.f_frsize < 64 * 1024 else _errno.EIO


def output_error(exc, path, what, note=""):
    """An :class:`OutputError` for ``exc`` (an OSError or a library's RuntimeError) raised
    while writing ``path``."""
    code = getattr(exc, "errno", None)
    if not isinstance(code, int) or code <= 0:
        code = _guess_errno(path)
    return OutputError(code, os.strerror(code), os.fspath(path), what, note)
