"""The sweep's --dry-run as a cost sheet: each run's CPU estimate is the runner's own
(``taichi_chute.run CONFIG --dry-run``'s ``cost``), a partly done run counts what its status
says is left, the worker plan's wall time comes from list scheduling over the workers, and the
summary line is there whatever the runs' states."""
import json
import os
import re
import textwrap

import pytest

from taichi_chute import run as runner
from taichi_chute import sweep as sw
from taichi_chute.config import config_to_toml
from taichi_chute.io import run_paths

# Three scenes of different size (so their costs differ) with a flow long enough that the
# estimates print with three significant figures.
SWEEP = """
threads_per_run = 1

[base]
scene = {box_x = 4.0, box_z = 4.0}
time = {settle_time = 10.0, duration = 3000.0}
sampling = {window = 0.05, sample_interval = 0.01, msd_lags = [0.01, 0.02]}
output = {checkpoint_interval = 0.05}

[[grid]]
zip = {"scene.n_particles" = [60, 120, 180]}
"""
NAMES = ["n_particles60", "n_particles120", "n_particles180"]


def _write(tmp_path, body=SWEEP):
    path = tmp_path / "s.toml"
    root = tmp_path / "out"
    path.write_text(f'root = "{root}"\n' + textwrap.dedent(body))
    return str(path), root


def _runner_cost(tmp_path, r, capsys):
    """The runner's dry-run cost for the config the sweep hands run ``r`` (what execute writes
    to its sweep-input.toml)."""
    cfg = tmp_path / f"{r.name}.toml"
    cfg.write_text(config_to_toml(r.config))
    capsys.readouterr()
    assert runner.main([str(cfg), "--dry-run"]) == 0
    return json.loads(capsys.readouterr().out)["cost"]


def _dry_run(args, capsys):
    capsys.readouterr()
    assert sw.main(args + ["--dry-run"]) == 0
    return capsys.readouterr().out.splitlines()


def _seconds(text):
    """'~3.62 min' -> 217.2 (the dry run's spans: s, min, h)."""
    value, unit = re.match(r"~?([0-9.e+-]+) (s|min|h)\b", text).groups()
    return float(value) * {"s": 1, "min": 60, "h": 3600}[unit]


def _summary(lines):
    line = lines[-1]
    m = re.fullmatch(r"summary: (\d+) finished, (\d+) partly done(?: \(.*\))?, (\d+) new, "
                     r"(\d+) total; ~([0-9.e+-]+) CPU h, ~([0-9.e+-]+) h wall", line)
    assert m, line
    counts = tuple(int(x) for x in m.groups()[:4])
    return counts, float(m.group(5)) * 3600, float(m.group(6)) * 3600


def test_each_runs_estimate_is_the_runners_and_the_total_their_sum(tmp_path, capsys):
    path, root = _write(tmp_path)
    s = sw.load_sweep(path)
    costs = {r.name: _runner_cost(tmp_path, r, capsys) for r in s.runs}
    assert len({round(c["cpu_seconds_estimate"]) for c in costs.values()}) == 3
    lines = _dry_run([path], capsys)
    assert not root.exists()  # a dry run writes nothing
    rows = {ln.split()[0]: ln for ln in lines[1:4]}
    assert list(rows) == NAMES
    for r in s.runs:
        want = costs[r.name]["cpu_seconds_estimate"]
        assert sw.run_estimate(r, "new")["cpu_seconds"] == want
        printed = rows[r.name].split("[new]")[1].strip()
        assert printed.split("  ")[0].endswith(" CPU")
        assert _seconds(printed) == pytest.approx(want, rel=5e-3)
    total = sum(c["cpu_seconds_estimate"] for c in costs.values())
    assert lines[4].startswith("total: ~")
    assert _seconds(lines[4][len("total: "):]) == pytest.approx(total, rel=5e-3)
    # the summary line is printed with every run new too
    counts, cpu, wall = _summary(lines)
    assert counts == (0, 0, 3, 3)
    assert cpu == pytest.approx(total, rel=5e-3)


def test_two_workers_list_schedule_between_half_the_total_and_all_of_it(tmp_path, capsys):
    path, _ = _write(tmp_path)
    s = sw.load_sweep(path)
    a, b, c = (_runner_cost(tmp_path, r, capsys)["wall_seconds_estimate"] for r in s.runs)
    assert a < b < c
    lines = _dry_run([path, "--workers", "2"], capsys)
    assert lines[-2].startswith("plan: 2 workers x 1 thread per run on ")
    _, cpu, wall = _summary(lines)
    assert cpu / 2 <= wall <= cpu
    # queue order: a and b start together, c on a's worker once a ends
    assert wall == pytest.approx(a + c, rel=5e-3)
    # longest first would put c alone and a after b: the plan says so
    assert "longest first: ~" in lines[-2]
    assert _seconds(lines[-2].split("longest first: ")[1]) == pytest.approx(max(c, a + b),
                                                                            rel=5e-3)
    # one worker runs them one after the other
    _, cpu1, wall1 = _summary(_dry_run([path, "--workers", "1"], capsys))
    assert wall1 == pytest.approx(cpu1, rel=5e-3) and cpu1 == pytest.approx(cpu, rel=5e-3)


def test_list_schedule_starts_each_run_on_the_first_free_worker():
    assert sw.list_schedule([3.0, 2.0, 2.0, 1.0], 2) == 4.0
    assert sw.list_schedule([1.0, 2.0, 3.0], 2) == 4.0   # 1 then 3 on one worker
    assert sw.list_schedule([1.0, 2.0, 3.0], 5) == 3.0
    assert sw.list_schedule([], 2) == 0.0


def test_summary_with_finished_and_partly_done_runs_counts_what_is_left(tmp_path, capsys):
    """A finished run costs nothing more, a run to resume what its status.json says is left of
    its simulated time (settling included), a new run all of it; the summary line counts them."""
    path, root = _write(tmp_path)
    s = sw.load_sweep(path)
    costs = {r.name: _runner_cost(tmp_path, r, capsys) for r in s.runs}
    done, half, new = NAMES
    for name in (done, half):
        (root / name).mkdir(parents=True)
    (root / done / "status.json").write_text(json.dumps(
        {"state": "finished", "wall_time": 100.0}))
    # settle_time 10 + 1000 of flow: a third of the 3010 simulated time units done
    (root / half / "status.json").write_text(json.dumps(
        {"state": "running", "time": 1010.0, "flow_time": 1000.0}))
    open(run_paths(str(root / half)).checkpoint, "wb").close()
    lines = _dry_run([path], capsys)
    rows = {ln.split()[0]: ln for ln in lines[1:4]}
    assert "[finished]  done" in rows[done]
    part = costs[half]["cpu_seconds_estimate"] * 2000.0 / 3010.0
    left, whole = rows[half].split("[resume]")[1].split(" CPU left")[0].split(" of ")
    assert _seconds(left.strip()) == pytest.approx(part, rel=5e-3)
    assert _seconds(whole) == pytest.approx(costs[half]["cpu_seconds_estimate"], rel=5e-3)
    counts, cpu, wall = _summary(lines)
    assert counts == (1, 1, 1, 3)
    assert "1 partly done (1 to resume)" in lines[-1]
    assert cpu == pytest.approx(part + costs[new]["cpu_seconds_estimate"], rel=5e-3)
    # an older runner's status holds the flow time alone: settling is added back
    (root / half / "status.json").write_text(json.dumps({"state": "running",
                                                         "flow_time": 1000.0}))
    est = sw.run_estimate(s.runs[1], "resume")
    assert est["progress_known"] and est["cpu_seconds_left"] == pytest.approx(part)
    # a checkpoint without a status: nothing says how far it got, so it counts in full
    os.remove(root / half / "status.json")
    est = sw.run_estimate(s.runs[1], "resume")
    assert not est["progress_known"]
    assert est["cpu_seconds_left"] == costs[half]["cpu_seconds_estimate"]
    assert "no status: counted in full" in _dry_run([path], capsys)[2]
    # every run finished: nothing left, and still a plan and a summary line
    for name in NAMES:
        (root / name).mkdir(parents=True, exist_ok=True)
        (root / name / "status.json").write_text(json.dumps({"state": "finished"}))
    lines = _dry_run([path], capsys)
    assert lines[-2] == "plan: nothing to run"
    assert lines[-1] == "summary: 3 finished, 0 partly done, 0 new, 3 total; ~0 CPU h, ~0 h wall"


def test_the_threads_a_run_gets_set_its_estimate_as_they_set_the_runners(tmp_path, capsys):
    """Without threads_per_run a run takes all cores (the runner's default); its estimate is the
    runner's for that config, and the plan says how many threads each run has."""
    path, _ = _write(tmp_path, SWEEP.replace("threads_per_run = 1\n", ""))
    s = sw.load_sweep(path)
    costs = [_runner_cost(tmp_path, r, capsys) for r in s.runs]
    for r, c in zip(s.runs, costs):
        assert sw.run_estimate(r, "new")["cpu_seconds"] == c["cpu_seconds_estimate"]
    lines = _dry_run([path, "--threads-per-run", "3", "--workers", "1"], capsys)
    assert lines[-2].startswith("plan: 1 worker x 3 threads per run on ")
    # 60-180 particles step on one thread whatever the threads (fewer than 2000 a team)
    _, cpu, wall = _summary(lines)
    assert wall == pytest.approx(cpu, rel=5e-3)
    assert cpu == pytest.approx(sum(c["cpu_seconds_estimate"] for c in costs), rel=5e-3)
