"""The report groups runs by the contact physics the engine compiled, as the contact plug
describes it (taichi_chute.contact.describe), not by re-deriving the linear law."""
import subprocess
import sys

from analysis.report.contacts import describe_contacts, law_of, same_contacts
from analysis.report.marks import contact_set


def _cfg(**contact):
    return {"contact": dict(contact), "time": {"steps_per_contact": 50.0}}


def test_hertz_mindlin_sets_of_different_stiffness_are_different_sets():
    a = contact_set(_cfg(model="hertz_mindlin", youngs_modulus=1e7), {})
    b = contact_set(_cfg(model="hertz_mindlin", youngs_modulus=1e5), {})
    assert a["law"] and b["law"]
    assert not same_contacts(a, b)
    assert same_contacts(a, contact_set(_cfg(model="hertz_mindlin", youngs_modulus=1e7), {}))
    # softening 100 at E = 1e7 is E = 1e5: the same contacts
    c = contact_set(_cfg(model="hertz_mindlin", youngs_modulus=1e7, softening=100.0), {})
    assert same_contacts(b, c)


def test_a_hertz_mindlin_set_is_described_by_its_own_numbers():
    text = describe_contacts(contact_set(
        _cfg(model="hertz_mindlin", youngs_modulus=1e6, restitution=0.7), {}))
    assert text.startswith("hertz_mindlin, E 1e+06")
    assert "restitution 0.7" in text and "gamma_n" not in text and "k_n" not in text


def test_linear_sets_equal_by_what_the_engine_builds():
    # softening 10 of k_n 2e6, gamma_n 50 sqrt(10) is k_n 2e5, gamma_n 50
    a = contact_set(_cfg(k_n=2e6, gamma_n=50.0 * 10 ** 0.5, softening=10.0), {})
    b = contact_set(_cfg(k_n=2e5, gamma_n=50.0), {})
    assert same_contacts(a, b)
    assert not same_contacts(a, contact_set(_cfg(k_n=2e5, gamma_n=40.0), {}))
    # a rolling resistance is different physics
    r = contact_set(_cfg(k_n=2e5, gamma_n=50.0,
                         rolling={"model": "sds", "k_roll": 1e3, "mu_roll": 0.1}), {})
    assert not same_contacts(b, r)
    assert "rolling sds (k_roll 1000, gamma_roll 0, mu_roll 0.1)" in describe_contacts(r)


def test_mixtures_of_one_material_are_one_contact_set():
    mix = {"species": [{"name": "light", "density": 1.0, "fraction": 0.5},
                       {"name": "heavy", "density": 3.0, "fraction": 0.5}]}
    a = contact_set(dict(_cfg(k_n=2e5, damping="restitution", restitution=0.9), scene=mix), {})
    mix["species"][1]["density"] = 1.5
    b = contact_set(dict(_cfg(k_n=2e5, damping="restitution", restitution=0.9), scene=mix), {})
    assert same_contacts(a, b)
    c = contact_set(dict(_cfg(k_n=2e5, damping="restitution", restitution=0.8), scene=mix), {})
    assert not same_contacts(b, c)


def test_a_config_this_version_cannot_read_falls_back_on_the_linear_rule():
    assert law_of({"contact": {"model": "jkr"}}) is None
    a = contact_set(_cfg(k_n=2e5, gamma_n=50.0), {})
    a["law"] = None
    assert same_contacts(a, contact_set(_cfg(k_n=2e5, gamma_n=50.0), {}))


def test_asking_the_plug_does_not_import_taichi():
    code = ("import sys; from analysis.report.contacts import law_of; "
            "assert law_of({'contact': {'model': 'hertz_mindlin'}}); "
            "print('taichi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_sets_with_different_per_pair_friction_are_different_sets_and_say_so():
    mix = {"species": [{"name": "light", "density": 1.0, "fraction": 0.5},
                       {"name": "heavy", "density": 3.0, "fraction": 0.5}]}
    plain = contact_set(dict(_cfg(friction=0.5), scene=mix), {})
    base = contact_set(dict(_cfg(friction=0.5, materials={"base": {"friction": 0.8}}),
                            scene=mix), {})
    pair = contact_set(dict(_cfg(friction=0.5, pairs=[{"species": ["light", "base"],
                                                       "friction": 0.8}]), scene=mix), {})
    assert base["law"] and pair["law"]
    assert not same_contacts(plain, base) and not same_contacts(base, pair)
    # a material every species and the base share is the plain set
    same = contact_set(dict(_cfg(friction=0.5, materials={
        "light": {"friction": 0.5}, "heavy": {"friction": 0.5}, "base": {"friction": 0.5}}),
        scene=mix), {})
    assert same_contacts(plain, same)
    assert "materials base friction 0.8 (geometric)" in describe_contacts(base)
    assert "pair light-base friction 0.8" in describe_contacts(pair)
