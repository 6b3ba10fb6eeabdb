"""Progress by test file when the tests run on several xdist workers (``-n 2``).

Without xdist pytest prints one line per test file already. With xdist the dots of all files
share one line, so this plugin, active in the controlling process only, prints a line each
time every test of a file has finished: the files and tests done so far, the file's result
counts and the seconds since the start.
"""
import collections
import time


class FileProgress:
    def __init__(self, config):
        self.config = config
        self.start = time.monotonic()
        self.total = collections.Counter()        # file -> tests collected
        self.done = collections.Counter()         # file -> tests finished
        self.outcomes = collections.defaultdict(collections.Counter)
        self.files_done = 0

    @staticmethod
    def _file(nodeid):
        return nodeid.split("::")[0]

    def pytest_xdist_node_collection_finished(self, node, ids):
        if not self.total:                        # every worker collects the same ids
            self.total.update(self._file(i) for i in ids)

    def pytest_runtest_logreport(self, report):
        f = self._file(report.nodeid)
        if report.failed:
            self.outcomes[f]["error" if report.when != "call" else "failed"] += 1
        elif report.when == "call" or (report.when == "setup" and report.skipped):
            self.outcomes[f]["skipped" if report.skipped else "passed"] += 1
        if report.when != "teardown":
            return
        self.done[f] += 1
        if self.done[f] == self.total.get(f, -1):
            self.files_done += 1
            counts = ", ".join(f"{n} {k}" for k, n in sorted(self.outcomes[f].items()))
            tr = self.config.pluginmanager.get_plugin("terminalreporter")
            if tr is None:
                return
            tr.ensure_newline()
            tr.write_line(f"[{self.files_done}/{len(self.total)} files, "
                          f"{sum(self.done.values())}/{sum(self.total.values())} tests, "
                          f"{time.monotonic() - self.start:.0f} s] {f}: {counts}")
