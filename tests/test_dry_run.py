"""``--dry-run`` (the resolved contact set, memory and cost as one JSON object) and the runner's
clean refusals: too many particles for the machine, an output path that is a file, an empty
config file. Every refusal is exit 2, one line, nothing written."""
import json
import math
import os
import subprocess
import sys

import pytest

from taichi_chute import resources
from taichi_chute.config import ContactConfig, load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(args, cwd):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "taichi_chute.run", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300, env=env)


def _one_error_line(p):
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [l for l in p.stderr.splitlines() if l.strip() and not l.startswith("[Taichi]")]
    assert len(lines) == 1, lines
    return lines[0]


def _analytic(k_n, m_eff, gamma_n):
    """Restitution and contact time of x'' + gamma x' + (k/m) x = 0 (written out here, not
    taken from taichi_chute.physics)."""
    w = math.sqrt(k_n / m_eff - gamma_n ** 2 / 4.0)
    return math.exp(-gamma_n * math.pi / (2.0 * w)), math.pi / w


def test_dry_run_prints_the_resolved_contact_set_and_writes_nothing(tmp_path):
    out = tmp_path / "never"
    p = _run(["--dry-run", "--output", str(out)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)  # exactly one JSON object on stdout
    assert not out.exists() and os.listdir(tmp_path) == []
    cfg = load_config(None, [f"output.directory={out}"])
    k_n = rep["pairs"][0]["k_n"]
    s = getattr(cfg.contact, "softening", 1.0)
    assert k_n == pytest.approx(cfg.contact.k_n / s)
    gamma = cfg.contact.gamma_n / math.sqrt(s)
    # light (m 1) and heavy (m 3): m_eff = m_i m_j / (m_i + m_j); against the base m_eff = m_i
    want = {"light-light": 0.5, "light-heavy": 0.75, "heavy-heavy": 1.5, "light-base": 1.0,
            "heavy-base": 3.0}
    assert [r["pair"] for r in rep["pairs"]] == list(want)
    for r in rep["pairs"]:
        assert r["m_eff"] == pytest.approx(want[r["pair"]])
        e, tc = _analytic(k_n, r["m_eff"], gamma)
        assert r["restitution"] == pytest.approx(e, rel=1e-12)
        assert r["contact_time"] == pytest.approx(tc, rel=1e-12)
        assert r["gamma_n"] == pytest.approx(gamma)
        assert r["k_t"] == pytest.approx(2.0 / 7.0 * k_n)
    if cfg.contact.k_n == 2e5 and cfg.contact.gamma_n == 50.0:
        # the study's restitutions at rho = 3 (light-light ... heavy-base), whatever softening
        got = [round(r["restitution"], 3) for r in rep["pairs"]]
        assert got == [0.883, 0.859, 0.806, 0.839, 0.737]
    tc_min = min(r["contact_time"] for r in rep["pairs"])
    assert rep["dt"] == pytest.approx(tc_min / rep["steps_per_contact"], rel=1e-12)
    assert rep["damping"] == cfg.contact.damping and rep["friction"] == cfg.contact.friction
    cost = rep["cost"]
    assert cost["particle_steps_per_time_unit"] == pytest.approx(cfg.scene.n_particles / rep["dt"])
    rate = (resources.PARTICLE_STEPS_PER_SECOND_ONE_THREAD if cost["cores"] == 1
            else resources.PARTICLE_STEPS_PER_CORE_SECOND)
    assert cost["cpu_seconds_per_time_unit_estimate"] == pytest.approx(
        cost["particle_steps_per_time_unit"] / rate)
    assert cost["wall_seconds_estimate"] == pytest.approx(
        cost["cpu_seconds_estimate"] / cost["cores"])
    # the engine's thread teams: at most one per ROWS_PER_TEAM particles, else one thread
    assert cost["cores"] == max(1, min(cost["threads"],
                                       cfg.scene.n_particles // resources.ROWS_PER_TEAM))
    assert "estimate" in cost["note"]
    assert rep["memory_bytes_estimate"] == resources.estimate_memory(cfg)["total"]
    assert rep["fits_machine_memory"] is True


def test_dry_run_of_a_bad_config_is_one_line(tmp_path):
    line = _one_error_line(_run(["--dry-run", "--set", "contact.k_n=-1"], cwd=tmp_path))
    assert "contact.k_n" in line
    assert os.listdir(tmp_path) == []


@pytest.mark.skipif(not hasattr(ContactConfig(), "softening"), reason="no contact.softening")
def test_dry_run_shows_a_softening_keeps_every_restitution(tmp_path):
    stiff = json.loads(_run(["--dry-run", "--set", "contact.softening=1"], cwd=tmp_path).stdout)
    soft = json.loads(_run(["--dry-run", "--set", "contact.softening=10"], cwd=tmp_path).stdout)
    assert soft["softening"] == 10.0
    for a, b in zip(stiff["pairs"], soft["pairs"]):
        assert b["k_n"] == pytest.approx(a["k_n"] / 10)
        assert b["restitution"] == pytest.approx(a["restitution"], rel=1e-12)
        assert b["contact_time"] == pytest.approx(a["contact_time"] * math.sqrt(10), rel=1e-12)
    # t_c/N follows the softening; the run's step is that lowered to divide the sample interval
    assert soft["dt_contact_rule"] == pytest.approx(stiff["dt_contact_rule"] * math.sqrt(10),
                                                    rel=1e-12)
    for rep in (stiff, soft):
        n = math.ceil(0.1 / rep["dt_contact_rule"])
        assert rep["dt"] == pytest.approx(0.1 / n, rel=1e-15) and rep["dt"] <= rep["dt_contact_rule"]
        assert rep["sampling"]["sample_steps"] == n


def test_too_many_particles_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "huge"
    args = ["--set", "scene.n_particles=100000000000", "--output", str(out)]
    line = _one_error_line(_run(args, cwd=tmp_path))
    assert line.startswith("error: scene.n_particles: 100000000000 needs about ")
    have = resources.machine_memory()["total"]
    assert f"this machine has {have / 2 ** 30:.3g} GiB" in line
    assert not out.exists()
    # a dry run reports the estimate (for sizing a bigger machine) and warns
    p = _run(["--dry-run", *args], cwd=tmp_path)
    assert p.returncode == 0
    rep = json.loads(p.stdout)
    assert rep["fits_machine_memory"] is False and rep["memory_bytes_estimate"] > have
    assert "would be refused" in p.stderr
    assert not out.exists()


def test_output_naming_an_existing_file_is_refused(tmp_path):
    f = tmp_path / "results.txt"
    f.write_text("keep me\n")
    for target in (f, f / "run1"):
        for how in (["--output", str(target)], ["--set", f"output.directory={target}"]):
            line = _one_error_line(_run(how, cwd=tmp_path))
            assert "output.directory" in line and "existing file" in line
    assert f.read_text() == "keep me\n" and sorted(os.listdir(tmp_path)) == ["results.txt"]


def test_empty_config_file_is_refused_and_says_why(tmp_path):
    for text in ("", "# nothing here\n\n[scene]\n"):
        cfg = tmp_path / "empty.toml"
        cfg.write_text(text)
        line = _one_error_line(_run([str(cfg), "--output", str(tmp_path / "o")], cwd=tmp_path))
        assert "sets nothing" in line and "defaults" in line
        assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_memory_estimate_matches_the_fields_the_engine_allocates(taichi_cpu):
    """The per-particle part of the estimate is the engine's, neighbour list's and reducer's
    field sizes; count the allocated fields and compare."""
    from taichi_chute._ti import ti
    from taichi_chute.reduce import StripReducer
    from taichi_chute.run import n_strips_for
    from taichi_chute.simulation import Simulation

    cfg = load_config(None, ["scene.n_particles=300", "scene.box_x=6", "scene.box_z=6",
                             "sampling.msd_lags=[0.5,1.0]"])
    sim = Simulation(cfg)
    lags = [int(round(l / cfg.sampling.sample_interval)) for l in cfg.sampling.msd_lags]
    red = StripReducer(sim.engine, n_strips_for(cfg), 1.0, cfg.sampling.fields, lags)

    def field_bytes(obj):
        total = 0
        for v in vars(obj).values():
            if isinstance(v, ti.Field):
                comps = v.n * v.m if isinstance(v, ti.MatrixField) else 1
                total += math.prod(v.shape) * comps * (8 if v.dtype == ti.f64 else 4)
        return total

    try:
        actual = field_bytes(sim.engine) + field_bytes(sim.engine.nl) + field_bytes(red)
        est = resources.device_bytes(cfg, n_base=sim.engine.n_base)
        # per-strip and per-species fields are not in the estimate (independent of n)
        assert sum(est.values()) == pytest.approx(actual, rel=0.03)
        assert est["msd_origins"] == red.n_origins * sim.n_particles * 12
        assert abs(resources.base_particle_count(cfg) - sim.engine.n_base) < \
            0.15 * sim.engine.n_base
    finally:
        sim.close()
