"""The runner's progress display: a tqdm bar on a terminal, plain lines in logs, nothing when
quiet. A stand-in simulation (step count, times, kinetic energy) keeps it free of Taichi."""
import io
import re

from taichi_chute.progress import Progress


class FakeSim:
    n_particles = 2000
    dt = 1e-3

    def __init__(self, step_count=0):
        self.step_count = step_count

    @property
    def time(self):
        return self.step_count * self.dt

    flow_time = 0.0

    def kinetic_energy(self):
        return 0.25


def test_log_lines_once_per_interval():
    sim, out = FakeSim(), io.StringIO()
    p = Progress(sim, 10_000, quiet=False, every=3600.0, file=out)
    assert not p.tty  # a StringIO is no terminal
    sim.step_count = 1000
    p("settle")  # within the interval: nothing
    p("settle", force=True)
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 1
    line = lines[0]
    assert line.startswith("[settle] t=    1.000")
    steps_per_s = float(re.search(r"(\d+) steps/s", line).group(1))
    assert steps_per_s > 0
    assert "particle-steps/s" in line and "ETA " in line and "KE=0.25" in line
    assert "\r" not in out.getvalue()


def test_terminal_bar_counts_particle_steps_from_a_resumed_start():
    sim, out = FakeSim(step_count=4000), io.StringIO()
    p = Progress(sim, 10_000, quiet=False, file=out, tty=True)
    sim.step_count = 5000
    p("flow", force=True)
    # tqdm counts particle-steps (steps times particles), so its rate is the throughput
    assert p.bar.n == 5000 * 2000 and p.bar.total == 10_000 * 2000
    assert p.bar.unit == " particle-steps"
    sim.step_count = 10_000
    p.close()
    text = out.getvalue()
    assert "\r" in text and text.endswith("\n")
    assert "20.0M/20.0M" in text
    assert re.search(r"[\d.]+[kMG]? particle-steps/s", text)
    assert "flow t=10.000 KE=0.25" in text


def test_quiet_prints_nothing():
    sim, out = FakeSim(), io.StringIO()
    p = Progress(sim, 100, quiet=True, file=out, tty=True)
    sim.step_count = 100
    p("flow", force=True)
    p.close()
    assert out.getvalue() == ""
