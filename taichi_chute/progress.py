"""Progress of a run on the terminal or in a log, built on tqdm.

On a terminal: a tqdm bar over the run's particle-steps (settle + tilt + flow), so its rate reads
in particle-steps/s and its ETA covers the whole run, with the phase, simulated time and kinetic
energy beside it. Elsewhere (a log file, a sweep's sweep.log, a pipe): one plain line every
``every`` seconds, since a bar redrawn with carriage returns is unreadable there. ``quiet``
prints nothing.
"""
from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Progress:
    """Call ``progress(phase)`` after each chunk of steps; ``close()`` when the run ends."""

    def __init__(self, sim, total_steps: int, quiet: bool, every: float = 10.0, file=None,
                 tty: bool | None = None):
        self.sim, self.total, self.quiet, self.every = sim, int(total_steps), quiet, every
        self.file = sys.stdout if file is None else file
        if tty is None:
            isatty = getattr(self.file, "isatty", None)
            tty = bool(isatty and isatty())
        self.tty = tty
        self.t0 = time.perf_counter()
        self.s0 = sim.step_count  # a resumed run's rate counts only this invocation's steps
        self.last = self.t0
        self.bar = None
        self.phase = ""
        if not quiet and tty:
            # counted in particle-steps, so that tqdm's rate is the engine's throughput
            n = sim.n_particles
            self.bar = tqdm(total=self.total * n, initial=self.s0 * n, unit=" particle-steps",
                            unit_scale=True, file=self.file, dynamic_ncols=True,
                            smoothing=0.1, leave=True)

    def __call__(self, phase: str, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        self.phase = phase
        if self.bar is not None:
            # the kinetic energy is a reduction over every particle: once a second is plenty
            if force or now - self.last >= 1.0:
                self.last = now
                self._postfix()
            self.bar.update(self.sim.step_count * self.sim.n_particles - self.bar.n)
            return
        if not force and now - self.last < self.every:
            return
        self.last = now
        print(self.line(phase, now), file=self.file, flush=True)

    def line(self, phase: str, now: float | None = None) -> str:
        """The plain progress line: times, steps/s, particle-steps/s, ETA, kinetic energy."""
        now = time.perf_counter() if now is None else now
        done = self.sim.step_count - self.s0
        rate = done / max(now - self.t0, 1e-9)
        left = max(self.total - self.sim.step_count, 0)
        eta = tqdm.format_interval(left / rate) if rate > 0 else "--:--"
        return (f"[{phase:>6}] t={self.sim.time:9.3f}  flow t={self.sim.flow_time:9.3f}  "
                f"{rate:8.0f} steps/s  "
                f"{tqdm.format_sizeof(rate * self.sim.n_particles)} particle-steps/s  "
                f"ETA {eta}  KE={self.sim.kinetic_energy():.5g}")

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"{self.phase} t={self.sim.time:.3f} "
                                 f"KE={self.sim.kinetic_energy():.4g}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self._postfix()
            self.bar.update(self.sim.step_count * self.sim.n_particles - self.bar.n)
            self.bar.close()
            self.bar = None
