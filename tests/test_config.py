"""Config layer: strict validation with one-line keyed errors, TOML round trip, overrides, runs/."""
import copy
import dataclasses
import glob
import importlib.util
import math
import os

import pytest

from taichi_chute.config import (
    ARCHS, DEFAULT_SCENE, PRECISIONS, SAMPLING_FIELDS, Config, ConfigError, Species,
    apply_overrides, config_from_dict, config_from_toml, config_to_toml, default_dt, load_config,
    min_contact_time, validate)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNS = os.path.join(ROOT, "runs")


def _set(d, path, value):
    """Set a dotted path like 'scene.species[1].fraction' in a nested dict (test helper)."""
    node = d
    parts = path.split(".")
    for i, part in enumerate(parts):
        name, _, idx = part.partition("[")
        last = i == len(parts) - 1
        if idx:
            seq = node.setdefault(name, [])
            j = int(idx[:-1])
            if last:
                seq[j] = value
            else:
                node = seq[j]
        elif last:
            node[name] = value
        else:
            node = node.setdefault(name, {})
    return d


def _delete(d, path):
    sec, key = path.split(".")
    del d[sec][key]
    return d


# (description, mutation of DEFAULT_SCENE, key the message must name, text it must contain)
BAD = [
    ("typo", lambda d: _set(d, "scene.thetta", 25.0), "scene.thetta", "did you mean scene.theta"),
    ("typo section", lambda d: _set(d, "contacts.k_n", 1.0), "contacts", "did you mean contact"),
    ("wrong section", lambda d: _set(d, "scene.dt", 1e-4), "scene.dt", "did you mean time.dt"),
    ("typo in species", lambda d: _set(d, "scene.species[1].densty", 3.0),
     "scene.species[1].densty", "did you mean scene.species[1].density"),
    ("str for float", lambda d: _set(d, "scene.theta", "steep"), "scene.theta", "a number"),
    ("float for int", lambda d: _set(d, "scene.n_particles", 1500.0), "scene.n_particles",
     "an integer"),
    ("bool for int", lambda d: _set(d, "scene.seed", True), "scene.seed", "an integer"),
    ("int for bool", lambda d: _set(d, "output.quiet", 1), "output.quiet", "true or false"),
    ("str for list", lambda d: _set(d, "sampling.fields", "velocity"), "sampling.fields",
     "a list"),
    ("table for species", lambda d: _set(d, "scene.species", {"name": "a"}), "scene.species",
     "array of tables"),
    ("section not a table", lambda d: _set(d, "time", 5), "time", "a table"),
    ("species without name", lambda d: _set(d, "scene.species[0]", {"density": 1.0}),
     "scene.species[0].name", "name"),
    ("nan", lambda d: _set(d, "time.duration", math.nan), "time.duration", "finite"),
    ("inf", lambda d: _set(d, "contact.k_n", math.inf), "contact.k_n", "finite"),
    ("fractions sum", lambda d: _set(d, "scene.species[1].fraction", 0.6),
     "scene.species[1].fraction", "sum"),
    ("fraction > 1", lambda d: _set(d, "scene.species[0].fraction", 1.5),
     "scene.species[0].fraction", "<= 1"),
    ("fraction 0", lambda d: _set(d, "scene.species[0].fraction", 0.0),
     "scene.species[0].fraction", "0 < fraction"),
    ("no particle of a species",
     lambda d: _set(_set(d, "scene.species[0].fraction", 1e-4), "scene.species[1].fraction",
                    1 - 1e-4), "scene.species[0].fraction", "one particle"),
    ("duplicate names", lambda d: _set(d, "scene.species[1].name", "light"),
     "scene.species[1].name", "unique"),
    ("empty name", lambda d: _set(d, "scene.species[0].name", "  "), "scene.species[0].name",
     "non-empty"),
    ("no species", lambda d: _set(d, "scene.species", []), "scene.species", "at least one"),
    ("density 0", lambda d: _set(d, "scene.species[1].density", 0.0),
     "scene.species[1].density", "0 < density"),
    ("density < 0", lambda d: _set(d, "scene.species[0].density", -1.0),
     "scene.species[0].density", "0 < density"),
    ("diameter 0", lambda d: _set(d, "scene.species[0].diameter", 0.0),
     "scene.species[0].diameter", "0 < diameter"),
    ("arrangement", lambda d: _set(d, "scene.arrangement", "stratified"), "scene.arrangement",
     "heavy_near_base"),
    ("damping", lambda d: _set(d, "contact.damping", "viscous"), "contact.damping",
     "restitution"),
    ("base", lambda d: _set(d, "scene.base", "rough"), "scene.base", "bumpy"),
    ("arch", lambda d: _set(d, "engine.arch", "tpu"), "engine.arch", "cuda"),
    ("precision", lambda d: _set(d, "engine.precision", "f16"), "engine.precision", "f32"),
    ("sampling field", lambda d: _set(d, "sampling.fields", ["velocity", "pressure"]),
     "sampling.fields[1]", "granular_temperature"),
    ("field twice", lambda d: _set(d, "sampling.fields", ["stress", "stress"]),
     "sampling.fields[1]", "twice"),
    ("no fields", lambda d: _set(d, "sampling.fields", []), "sampling.fields", "one or more"),
    ("restitution 0", lambda d: _set(d, "contact.restitution", 0.0), "contact.restitution",
     "0 < restitution <= 1"),
    ("restitution > 1", lambda d: _set(d, "contact.restitution", 1.2), "contact.restitution",
     "0 < restitution <= 1"),
    ("friction < 0", lambda d: _set(d, "contact.friction", -0.1), "contact.friction",
     "0 <= friction"),
    ("k_n 0", lambda d: _set(d, "contact.k_n", 0.0), "contact.k_n", "0 < k_n"),
    ("k_t < 0", lambda d: _set(d, "contact.k_t", -1.0), "contact.k_t", "0 <= k_t"),
    ("overdamped", lambda d: _set(d, "contact.gamma_n", 1000.0), "contact.gamma_n", "overdamps"),
    ("box_x small", lambda d: _set(d, "scene.box_x", 2.0), "scene.box_x", "3 neighbour cells"),
    ("box_z small", lambda d: _set(d, "scene.box_z", 3.0), "scene.box_z", "3 neighbour cells"),
    ("lattice in contact", lambda d: _set(d, "scene.lattice_spacing", 1.0),
     "scene.lattice_spacing", "max diameter"),
    ("n_particles 0", lambda d: _set(d, "scene.n_particles", 0), "scene.n_particles",
     "1 <= n_particles"),
    ("theta 90", lambda d: _set(d, "scene.theta", 90.0), "scene.theta", "theta < 90"),
    ("theta < 0", lambda d: _set(d, "scene.theta", -5.0), "scene.theta", "0 <= theta"),
    ("base_seal 0.5", lambda d: _set(d, "scene.base_seal", 0.5), "scene.base_seal",
     "0 <= base_seal < 0.5"),
    ("base_seal < 0", lambda d: _set(d, "scene.base_seal", -0.1), "scene.base_seal",
     "0 <= base_seal < 0.5"),
    ("seed < 0", lambda d: _set(d, "scene.seed", -1), "scene.seed", "0 <= seed"),
    ("tagged differ", lambda d: _set(d, "scene.arrangement", "tagged"),
     "scene.species[1].density", "identical"),
    ("hnb one species",
     lambda d: _set(_set(d, "scene.species", [{"name": "a"}]), "scene.arrangement",
                    "heavy_near_base"), "scene.arrangement", "two species"),
    ("dt too big", lambda d: _set(d, "time.dt", 0.01), "time.dt", "t_c/10"),
    ("dt 0", lambda d: _set(d, "time.dt", 0.0), "time.dt", "0 < dt"),
    ("steps per contact", lambda d: _set(d, "time.steps_per_contact", 4.0),
     "time.steps_per_contact", "10 <="),
    ("duration 0", lambda d: _set(d, "time.duration", 0.0), "time.duration", "0 < duration"),
    ("settle < 0", lambda d: _set(d, "time.settle_time", -1.0), "time.settle_time",
     "0 <= settle_time"),
    ("window not multiple", lambda d: _set(d, "sampling.window", 0.25), "sampling.window",
     "multiple"),
    ("window < interval", lambda d: _set(d, "sampling.window", 0.05), "sampling.window",
     "multiple (>= 1)"),
    ("window > duration", lambda d: _set(d, "sampling.window", 400.0), "sampling.window",
     "time.duration"),
    ("interval < dt", lambda d: _set(d, "sampling.sample_interval", 1e-6),
     "sampling.sample_interval", "sample_interval"),
    ("strip 0", lambda d: _set(d, "sampling.strip_width", 0.0), "sampling.strip_width",
     "0 < strip_width"),
    ("lag not multiple", lambda d: _set(d, "sampling.msd_lags", [0.55]), "sampling.msd_lags[0]",
     "multiple"),
    ("lag > window", lambda d: _set(d, "sampling.msd_lags", [0.5, 40.0]), "sampling.msd_lags[1]",
     "lag"),
    ("lags unordered", lambda d: _set(d, "sampling.msd_lags", [1.0, 0.5]),
     "sampling.msd_lags[1]", "increasing"),
    ("checkpoint 0", lambda d: _set(d, "output.checkpoint_interval", 0.0),
     "output.checkpoint_interval", "0 < checkpoint_interval"),
    ("empty directory", lambda d: _set(d, "output.directory", ""), "output.directory",
     "non-empty"),
    ("threads 0", lambda d: _set(d, "engine.threads", 0), "engine.threads", "1 <= threads"),
    ("skin 0", lambda d: _set(d, "engine.skin", 0.0), "engine.skin", "0 < skin"),
]


@pytest.mark.parametrize("what,mutate,key,text", BAD, ids=[b[0] for b in BAD])
def test_bad_config_names_key(what, mutate, key, text):
    d = mutate(copy.deepcopy(DEFAULT_SCENE))
    with pytest.raises(ConfigError) as exc:
        config_from_dict(d)
    msg = str(exc.value)
    assert msg.startswith(key + ":"), msg
    assert exc.value.key == key
    assert text in msg, msg
    assert "\n" not in msg
    assert isinstance(exc.value, ValueError)


def test_choice_errors_list_allowed_values():
    for key, choices in (("engine.arch", ARCHS), ("engine.precision", PRECISIONS)):
        with pytest.raises(ConfigError) as exc:
            load_config(None, [f"{key}=nonsense"])
        assert all(c in str(exc.value) for c in choices)


def test_fraction_tolerance():
    ok = copy.deepcopy(DEFAULT_SCENE)
    _set(ok, "scene.species[1].fraction", 0.5 + 5e-10)
    config_from_dict(ok)
    _set(ok, "scene.species[1].fraction", 0.5 + 5e-9)
    with pytest.raises(ConfigError):
        config_from_dict(ok)


def test_defaults_and_default_scene_valid():
    assert validate(Config()) == Config()
    cfg = load_config(None)
    assert cfg.scene.n_particles == 1500
    assert (cfg.scene.box_x, cfg.scene.box_z) == (10.0, 10.0)
    assert [s.density for s in cfg.scene.species] == [1.0, 3.0]
    assert [s.fraction for s in cfg.scene.species] == [0.5, 0.5]
    assert cfg.scene.theta == 25.0
    assert cfg.time.duration == 200 and cfg.time.settle_time <= 10
    # the demo: the study's material softened tenfold, dt from the lightest pair's contact time
    assert cfg.contact.softening == 10.0 and cfg.time.steps_per_contact == 20.0
    assert default_dt(cfg) == pytest.approx(min_contact_time(cfg) / 20)
    stiff = load_config(None, ["contact.softening=1", "time.steps_per_contact=50"])
    assert 9e-5 < default_dt(stiff) < 1.1e-4
    assert default_dt(cfg) / default_dt(stiff) == pytest.approx(50 / 20 * 10 ** 0.5)


def test_config_from_dict_does_not_mutate_input():
    d = copy.deepcopy(DEFAULT_SCENE)
    before = copy.deepcopy(d)
    config_from_dict(d)
    apply_overrides(d, ["scene.theta=29", "scene.species[0].density=2"])
    assert d == before == DEFAULT_SCENE


def test_validate_built_config():
    cfg = Config()
    cfg.scene.species[0].fraction = 0.7
    with pytest.raises(ConfigError, match=r"^scene\.species\[1\]\.fraction:"):
        validate(cfg)
    cfg = Config()
    cfg.scene.theta = "25"
    with pytest.raises(ConfigError, match=r"^scene\.theta:"):
        validate(cfg)
    cfg = Config()
    cfg.engine.precision = "f16"
    with pytest.raises(ConfigError, match="engine.precision"):
        validate(cfg)
    cfg = Config()
    cfg.scene.theta = 29  # int is a fine float
    out = validate(cfg)
    assert out.scene.theta == 29.0 and isinstance(out.scene.theta, float)


def _tricky():
    cfg = load_config(None)
    cfg.output.directory = 'out/we"ird\\dir/\u00e9\t#x'
    cfg.scene.species = [Species("a b", 1.0, 1 / 3), Species("c=d", 2.0, 1 / 3),
                         Species("[e]", 2.5, 1 / 3)]
    cfg.contact.k_t = 1.0 / 7.0 * 2e5
    cfg.time.dt = 1e-4 / 3
    cfg.engine.threads = 3
    cfg.contact.k_n = 1.2345678901234567e5
    cfg.scene.seed = 2 ** 62 + 1
    return validate(cfg)


@pytest.mark.parametrize("make", [Config, lambda: load_config(None), _tricky],
                         ids=["dataclass_defaults", "default_scene", "tricky"])
def test_toml_round_trip(make):
    cfg = make()
    text = config_to_toml(cfg)
    back = config_from_toml(text)
    assert back == cfg
    assert config_to_toml(back) == text
    # exact floats, not merely approximately equal ones
    assert [s.fraction for s in back.scene.species] == [s.fraction for s in cfg.scene.species]


def test_round_trip_none_means_default():
    cfg = load_config(None, ["contact.k_t=100.0"])
    assert config_from_toml(config_to_toml(cfg)).contact.k_t == 100.0
    cfg = load_config(None)
    assert cfg.contact.k_t is None and "k_t" not in config_to_toml(cfg)
    assert config_from_toml(config_to_toml(cfg)).contact.k_t is None


def test_overrides():
    cfg = load_config(None, ["scene.theta=29", "time.duration=5", "engine.precision=f32",
                             'sampling.fields=["velocity"]', "engine.threads=2",
                             "output.directory=out/try 1", "scene.species[1].density=5",
                             "sampling.window=1", "output.quiet=true"])
    assert cfg.scene.theta == 29.0
    assert cfg.time.duration == 5.0
    assert cfg.engine.precision == "f32"
    assert cfg.sampling.fields == ["velocity"]
    assert cfg.engine.threads == 2
    assert cfg.output.directory == "out/try 1"
    assert cfg.scene.species[1].density == 5.0
    assert cfg.output.quiet is True
    assert load_config(None).scene.theta == 25.0  # the embedded default is untouched
    assert load_config(None, ["engine.threads=none"]).engine.threads is None
    # a str field takes the text even when it would parse as a number
    assert load_config(None, ["scene.species[0].name=2"]).scene.species[0].name == "2"
    # later overrides win; two together may fix what one alone breaks
    cfg = load_config(None, ["scene.species[0].fraction=0.3", "scene.species[1].fraction=0.7"])
    assert [s.fraction for s in cfg.scene.species] == [0.3, 0.7]
    cfg = load_config(None, ['scene.species=[{name="solo"}]'])
    assert [s.name for s in cfg.scene.species] == ["solo"]


@pytest.mark.parametrize("item,key,text", [
    ("scene.thetta=29", "scene.thetta", "did you mean scene.theta"),
    ("scenery.theta=29", "scenery", "did you mean scene"),
    ("time.settle=3", "time.settle", "settle_time"),
    ("scene.theta", "scene.theta", "key=value"),
    ("scene.species[5].density=2", "scene.species[5]", "index out of range"),
    ("scene.theta[0]=2", "scene.theta", "not a list"),
    ("scene.theta.x=2", "scene.theta.x", "not a table"),
    ("scene.theta=abc", "scene.theta", "a number"),
    ("engine.precision=f16", "engine.precision", "f32, f64"),
    ("sampling.fields=[velocity]", "sampling.fields", "a list"),
])
def test_bad_overrides(item, key, text):
    with pytest.raises(ConfigError) as exc:
        load_config(None, [item])
    msg = str(exc.value)
    assert msg.startswith(key + ":"), msg
    assert text in msg and "\n" not in msg


def test_load_config_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene]\ntheta = = 3\n")
    with pytest.raises(ConfigError, match="invalid TOML") as exc:
        load_config(str(bad))
    assert str(bad) in str(exc.value) and "\n" not in str(exc.value)
    typo = tmp_path / "typo.toml"
    typo.write_text("[time]\nduraton = 5.0\n")
    with pytest.raises(ConfigError, match=r"^time\.duraton: .*did you mean time\.duration"):
        load_config(str(typo))
    good = tmp_path / "good.toml"
    good.write_text('[scene]\ntheta = 27\n[engine]\nprecision = "f32"\n')
    cfg = load_config(str(good), ["scene.theta=28"])
    assert cfg.scene.theta == 28.0 and cfg.engine.precision == "f32"
    # absent keys and sections take the dataclass defaults
    assert cfg.scene.n_particles == Config().scene.n_particles
    assert cfg.contact == Config().contact


# ---- runs/ --------------------------------------------------------------------------------

def _run_files():
    # runs/sweeps/ holds sweep files for taichi_chute.sweep (tests/test_sweep.py), not scenes
    sweeps = os.path.join(RUNS, "sweeps") + os.sep
    return sorted(p for p in glob.glob(os.path.join(RUNS, "**", "*.toml"), recursive=True)
                  if not p.startswith(sweeps))


def test_runs_directory_complete():
    rel = {os.path.relpath(p, RUNS) for p in _run_files()}
    assert len([r for r in rel if r.startswith("binary/")]) == 5 * 5 * 2
    for rho in ("1.5", "2", "3", "5", "10"):
        for f in ("0.2", "0.4", "0.5", "0.6", "0.8"):
            for th in ("25", "29"):
                assert f"binary/rho{rho}_fL{f}_theta{th}.toml" in rel
    assert "arrangement/rho3_fL0.5_theta25_heavy_near_base.toml" in rel
    assert "arrangement/rho3_fL0.5_theta25_light_near_base.toml" in rel
    assert "control/tagged_fL0.5_theta25.toml" in rel
    assert len([r for r in rel if r.startswith("ternary/")]) == 4
    assert "default.toml" in rel and "fast.toml" in rel and "hertz_mindlin.toml" in rel
    assert len(rel) == 60


@pytest.mark.parametrize("path", _run_files(), ids=lambda p: os.path.relpath(p, RUNS))
def test_every_run_file_loads_and_round_trips(path):
    cfg = load_config(path)
    assert validate(cfg) == cfg
    assert config_from_toml(config_to_toml(cfg)) == cfg


def test_run_file_contents():
    cfgs = {os.path.relpath(p, RUNS): load_config(p) for p in _run_files()}
    study = {k: c for k, c in cfgs.items() if k != "default.toml"}
    for rel, c in study.items():
        assert c.scene.n_particles == 10000, rel
        assert (c.scene.box_x, c.scene.box_z) == (20.0, 20.0), rel
        assert c.time.settle_time == 20.0 and c.time.duration >= 3000.0, rel
        assert c.output.directory == "out/" + rel[:-5], rel
        assert c.sampling.window == 20.0 and "msd" in c.sampling.fields, rel
    assert len({c.output.directory for c in cfgs.values()}) == len(cfgs)
    assert len({c.scene.seed for c in study.values()}) == len(study)

    fast = cfgs["fast.toml"]
    # the fast preset softens the study's material (same k_n and gamma_n, softened tenfold), so
    # every pair keeps the stiff set's restitution
    assert (fast.contact.k_n, fast.contact.gamma_n, fast.contact.softening,
            fast.time.steps_per_contact) == (2.0e5, 50.0, 10.0, 20.0)
    assert "restitution" not in open(os.path.join(RUNS, "fast.toml")).read()
    c = cfgs["binary/rho10_fL0.2_theta29.toml"]
    assert [(s.name, s.density, s.fraction) for s in c.scene.species] == [
        ("light", 1.0, 0.2), ("heavy", 10.0, 0.8)]
    assert c.scene.theta == 29.0 and c.scene.arrangement == "mixed"
    assert cfgs["arrangement/rho3_fL0.5_theta25_heavy_near_base.toml"].scene.arrangement == \
        "heavy_near_base"
    assert cfgs["arrangement/rho3_fL0.5_theta25_light_near_base.toml"].scene.arrangement == \
        "light_near_base"
    t = cfgs["control/tagged_fL0.5_theta25.toml"].scene
    assert t.arrangement == "tagged" and [s.density for s in t.species] == [1.0, 1.0]
    tern = {k: c for k, c in cfgs.items() if k.startswith("ternary/")}
    comps = sorted(tuple(round(s.fraction, 6) for s in c.scene.species) for c in tern.values())
    assert comps == sorted([(0.333333,) * 3, (0.7, 0.2, 0.1), (0.1, 0.7, 0.2), (0.2, 0.1, 0.7)])
    for c in tern.values():
        assert [(s.name, s.density) for s in c.scene.species] == [
            ("light", 1.0), ("medium", 2.0), ("heavy", 3.0)]


def test_default_toml_is_default_scene():
    assert load_config(os.path.join(RUNS, "default.toml")) == load_config(None)


def test_runs_up_to_date_with_generator(capsys):
    spec = importlib.util.spec_from_file_location("runs_generate", os.path.join(RUNS, "generate.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--check"]) == 0, capsys.readouterr().err


def test_config_fields_unchanged():
    # The engine reads these names and defaults; changing one must be a deliberate edit here.
    snapshot = {
        "scene": dict(box_x=20.0, box_z=20.0, n_particles=10000,
                      species=[Species("light", 1.0, 0.5, 1.0), Species("heavy", 3.0, 0.5, 1.0)],
                      base="bumpy", base_thickness=1.2, base_seal=0.05, theta=25.0,
                      arrangement="mixed", seed=0,
                      lattice_spacing=1.1, initial_speed=0.5),
        "contact": dict(model="linear", k_n=2.0e5, k_t=None, damping="gamma", gamma_n=50.0,
                        restitution=0.88, gamma_t=0.0, tangential_history="rotate",
                        friction=0.5, softening=1.0,
                        youngs_modulus=1.0e7, poisson_ratio=0.3, tangential_damping=1.0,
                        impact_velocity=1.0, rolling=None, materials=None,
                        mixing="geometric", pairs=None),
        "time": dict(dt=None, steps_per_contact=50.0, settle_time=20.0, tilt_time=0.0,
                     duration=100.0, stop_at_steady=False),
        "sampling": dict(sample_interval=0.1, window=20.0, strip_width=1.0,
                         fields=list(SAMPLING_FIELDS[:-1]), msd_lags=[0.5, 1.0, 2.0, 4.0]),
        "output": dict(directory="out/default", checkpoint_interval=50.0, quiet=False,
                       snapshot_interval=None, snapshot_base=None),
        "engine": dict(arch="cpu", precision="f64", threads=None, skin=0.15, neighbor_capacity=0,
                       sort_interval=1000),
    }
    cfg = Config()
    assert [f.name for f in dataclasses.fields(cfg)] == list(snapshot)
    for sec, fields in snapshot.items():
        obj = getattr(cfg, sec)
        assert [f.name for f in dataclasses.fields(obj)] == list(fields), sec
        assert {k: getattr(obj, k) for k in fields} == fields, sec
