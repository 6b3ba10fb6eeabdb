"""Progress line on rank 0: step, simulated time, steps/s, ETA, total energy.

On a terminal the line is rewritten in place; in a batch log (not a TTY) a plain line is
printed every ``interval`` steps (automatic: about every 5 % of the run or 30 s).
"""
import sys
import time


def _hms(seconds):
    if seconds != seconds or seconds == float("inf"):
        return "--:--:--"
    s = int(seconds)
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Progress of a run: ``start``, ``update`` after each block of steps, ``finish``.

    log : optional callable(text) that receives the same lines as a batch log gets (the
    run log), also when the stream is a terminal."""

    def __init__(self, total_steps, interval=0, enabled=True, stream=None, log=None):
        self.total = max(int(total_steps), 1)
        self.enabled = enabled
        self.log = log
        self.stream = stream or sys.stdout
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = interval
        self.auto_every = max(self.total // 20, 1)
        self.t_start = None
        self.t_last = None
        self.step_first = 0
        self.warm = False

    def start(self, sim):
        self.t_start = self.t_last = self.t_logged = time.perf_counter()
        self.step_first = self.step_logged = sim.step

    def _line(self, sim, now):
        done = sim.step - self.step_first
        rate = done / (now - self.t_start) if now > self.t_start else 0.0
        eta = (self.total - sim.step) / rate if rate > 0 else float("inf")
        ke, ie, _ = sim.energy
        return (f"step {sim.step:>8d}/{self.total}  t = {sim.t:.4e} s  "
                f"{rate:8.1f} steps/s  ETA {_hms(eta)}  E = {ke + ie:.4e} J/m")

    def update(self, sim):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not self.warm:
            # the rate counts from the end of the first block: on several ranks the staged
            # step's kernels compile during the first step of a first run
            self.warm = True
            took = now - self.t_start
            if took > 5.0:
                note = (f"first {sim.step - self.step_first} step(s) took {took:.1f} s "
                        "(kernels compiled on first use); rate and ETA count from here\n")
                if self.log is not None:
                    self.log(note)
                self.stream.write(note)
                self.stream.flush()
            self.t_start = self.t_last = self.t_logged = now
            self.step_first = self.step_logged = sim.step
            return
        due = (sim.step // self.interval > self.step_logged // self.interval) \
            if self.interval > 0 else \
            (sim.step // self.auto_every > self.step_logged // self.auto_every
             or now - self.t_logged >= 30.0)
        if due:
            line = self._line(sim, now)
            if self.log is not None:
                self.log(line + "\n")
            if not self.tty:
                self.stream.write(line + "\n")
                self.stream.flush()
            self.step_logged = sim.step
            self.t_logged = now
        if self.tty and now - self.t_last >= 0.5:
            self.stream.write("\r" + self._line(sim, now))
            self.stream.flush()
            self.t_last = now

    def finish(self, sim, wall):
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + self._line(sim, time.perf_counter()) + "\n")
        done = f"done: {sim.step} steps, t = {sim.t:.6e} s, wall {wall:.2f} s\n"
        self.stream.write(done)
        self.stream.flush()
        if self.log is not None:
            self.log(done)
