"""summary.png: what is drawn (axes, labels, the data on each line), from a hand-built Dataset."""
import numpy as np
import pytest

from taichi_chute import io
from taichi_chute.summary_plot import DILUTE_PACKING_FRACTION, draw, write_summary

NY, NT = 8, 5
SPECIES = ["light", "heavy"]


def _dataset():
    rng = np.random.default_rng(3)
    y = np.arange(NY) + 0.5
    tb = np.stack([np.arange(NT) * 10.0, np.arange(1, NT + 1) * 10.0], 1)
    phi = np.empty((NT, NY, 2))
    # a bed that segregates: heavy gathers near the base, light near the top; the top strip
    # is dilute (phi < DILUTE_PACKING_FRACTION) and must be left out of the concentration
    for k in range(NT):
        f_heavy = 0.5 + 0.06 * k * np.linspace(1, -1, NY)
        total = np.full(NY, 0.58)
        total[-1] = 0.5 * DILUTE_PACKING_FRACTION
        phi[k, :, 1] = total * f_heavy
        phi[k, :, 0] = total * (1 - f_heavy)
    vx = np.tile(0.4 * y ** 1.5, (NT, 1)) + rng.normal(0, 0.01, (NT, NY))
    com = np.stack([4.0 + 0.2 * np.arange(NT), 4.0 - 0.2 * np.arange(NT)], 1)
    ke_t = np.stack([100.0 + 5 * np.arange(NT), 300.0 + 15 * np.arange(NT)], 1)
    ke_r = 0.1 * ke_t
    ds = io.build_dataset(
        tb, {"packing_fraction": phi, "mixture_velocity_x": vx, "center_of_mass_y": com,
             "kinetic_energy_translational": ke_t, "kinetic_energy_rotational": ke_r},
        y=y, y_bounds=np.stack([y - 0.5, y + 0.5], 1), species=SPECIES, density=[1, 3],
        mass=[1, 3], diameter=[1, 1], attrs={"title": "synthetic chute"})
    return ds


def _axes(fig):
    return {ax.get_xlabel(): ax for ax in fig.axes}


def test_summary_draws_last_window_profiles_and_histories():
    ds = _dataset()
    fig = draw(ds)
    axes = _axes(fig)
    assert len(fig.axes) == 5
    phi_ax = axes["packing fraction phi"]
    assert phi_ax.get_ylabel() == "height y (d)"
    assert "t = 40 to 50" in phi_ax.get_title()  # the last window
    (line,) = phi_ax.get_lines()
    np.testing.assert_allclose(line.get_xdata(), ds.packing_fraction.isel(time=-1).sum("species"))
    np.testing.assert_allclose(line.get_ydata(), ds.y)

    (vline,) = axes["v_x (sqrt(g d))"].get_lines()
    np.testing.assert_allclose(vline.get_xdata(), ds.mixture_velocity_x.isel(time=-1))
    assert vline.get_xdata().max() == pytest.approx(0.4 * 7.5 ** 1.5, abs=0.05)

    f_ax = axes["concentration f_i = phi_i / phi"]
    lines = {l.get_label(): l for l in f_ax.get_lines()}
    assert set(lines) == set(SPECIES)
    fh = lines["heavy"].get_xdata()
    # last window: f_heavy = 0.5 + 0.24 at the base, 0.5 - 0.24 at the top; dilute top strip NaN
    assert fh[0] == pytest.approx(0.74) and np.isnan(fh[-1])
    np.testing.assert_allclose(lines["light"].get_xdata()[:-1] + fh[:-1], 1.0)
    assert f_ax.get_xlim() == pytest.approx((-0.02, 1.02))

    com_ax = [a for a in fig.axes if a.get_ylabel() == "centre of mass y (d)"][0]
    c = {l.get_label(): l for l in com_ax.get_lines()}
    np.testing.assert_allclose(c["light"].get_xdata(), [5, 15, 25, 35, 45])
    np.testing.assert_allclose(c["light"].get_ydata(), 4.0 + 0.2 * np.arange(NT))
    np.testing.assert_allclose(c["heavy"].get_ydata(), 4.0 - 0.2 * np.arange(NT))

    ke_ax = [a for a in fig.axes if a.get_ylabel() == "kinetic energy (m g d)"][0]
    (kl,) = ke_ax.get_lines()
    np.testing.assert_allclose(kl.get_ydata(), 1.1 * (400.0 + 20 * np.arange(NT)))
    assert fig._suptitle.get_text() == "synthetic chute"


def test_missing_fields_say_so_and_file_is_a_png(tmp_path):
    ds = _dataset().drop_vars(["mixture_velocity_x", "kinetic_energy_translational",
                               "kinetic_energy_rotational"])
    fig = draw(ds)
    v_ax = _axes(fig)["v_x (sqrt(g d))"]
    assert not v_ax.get_lines()
    assert any("not sampled" in t.get_text() for t in v_ax.texts)
    nc = tmp_path / "profiles.nc"
    io.write_dataset_atomic(_dataset(), str(nc))
    out = tmp_path / "summary.png"
    write_summary(str(nc), str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (tmp_path / "summary.png.tmp").exists()
