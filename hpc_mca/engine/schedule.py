"""When something happens during a run: one vocabulary for sensors, snapshots, checkpoints,
energy checks and the column hand-over.

A :class:`Schedule` is due after a step when any of its cadences is: every N steps (the
step counter is a multiple of N), every T of simulated time (the time passed the next
multiple of T), at given simulated times, or every W seconds of wall clock (decided by the
caller, which agrees it over the ranks). Times are compared with a relative tolerance of
1e-12, so a schedule lands on the step that reaches its time even with round-off.
"""
import math

REL = 1e-12


class Schedule:
    """every_steps (0 = off), every_time (s, 0 = off), at_times (s), every_wall (s, 0 = off)."""

    def __init__(self, every_steps=0, every_time=0.0, at_times=(), every_wall=0.0):
        self.every_steps = int(every_steps or 0)
        self.every_time = float(every_time or 0.0)
        self.every_wall = float(every_wall or 0.0)
        self.at_times = sorted(float(t) for t in at_times)
        self.next_time = self.every_time if self.every_time > 0 else math.inf

    @property
    def active(self):
        return self.every_steps > 0 or self.every_time > 0 or bool(self.at_times) or \
            self.every_wall > 0

    def next_step_after(self, step):
        """The next step counter value > step at which the step cadence is due (inf)."""
        if self.every_steps <= 0:
            return math.inf
        return (step // self.every_steps + 1) * self.every_steps

    def next_event_time(self):
        """The next simulated time at which a time cadence is due (inf)."""
        nxt = self.next_time
        if self.at_times:
            nxt = min(nxt, self.at_times[0])
        return nxt

    def due(self, step, t, wall_due=False):
        """Whether the schedule is due after the step that reached (step, t); advances the
        time cursors past t."""
        due = bool(wall_due)
        if self.every_steps > 0 and step % self.every_steps == 0:
            due = True
        while self.at_times and t >= self.at_times[0] * (1 - REL):
            self.at_times.pop(0)
            due = True
        if t >= self.next_time * (1 - REL):
            due = True
            while self.next_time <= t * (1 + REL):
                self.next_time += self.every_time
        return due

    def restart_at(self, t, next_time=None):
        """Continue after a restart at simulated time t: explicit times before it are done,
        and the time cadence resumes at ``next_time`` (stored in the checkpoint) or at the
        first multiple of every_time after t."""
        self.at_times = [x for x in self.at_times if x > t * (1 + REL)]
        if self.every_time > 0:
            if next_time is not None and math.isfinite(next_time):
                self.next_time = next_time
            else:
                self.next_time = (math.floor(t / self.every_time * (1 + REL)) + 1) * \
                    self.every_time
