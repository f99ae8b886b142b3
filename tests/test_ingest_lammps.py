"""LAMMPS round trip: benchmarks/lammps_segregation.py --dump on a tiny chute, ingested, against
LAMMPS's own centre-of-mass averages of the same samples (fix ave/time, com.txt).

Skipped when LAMMPS (pip install "lammps[mpi]", the project's .[lammps] extra) is missing.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.lammps_peer import lammps_available  # noqa: E402

if not lammps_available():
    pytest.skip("LAMMPS (lmp + mpirun with GRANULAR) not installed", allow_module_level=True)

from analysis.ingest.__main__ import main  # noqa: E402
from benchmarks.lammps_segregation import read_com, run_seed  # noqa: E402

TINY = ["scene.n_particles=200", "scene.box_x=5", "scene.box_z=5", "time.settle_time=1",
        "time.duration=2", "sampling.window=1", "sampling.msd_lags=[0.5]",
        "output.checkpoint_interval=1"]


def test_lammps_dumps_ingest_to_the_dataset(tmp_path, capsys):
    st = run_seed(7, str(tmp_path), 1, TINY, dump=True)
    wd = tmp_path / "lammps_ref_s7"
    assert st["state"] == "finished"
    dumps = sorted((wd / "dump").glob("dump.*.gz"))
    # the tilt (step 0) and every sample interval of the 2 time units after it
    assert len(dumps) == 1 + st["flow_steps"] // st["every"]
    out = tmp_path / "ingested"
    rc = main([str(wd / "dump" / "dump.*.gz"), "--species", "1=light:1.0", "2=heavy:3.0",
               "--theta", "25", "--dt", repr(st["dt"]), "--sample-interval", "0.1",
               "--window", "1", "--msd-lags", "0.5", "--arrangement", "mixed",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    with xr.open_dataset(out / "profiles.nc") as ds:
        ds = ds.load()
    assert ds.sizes["time"] == 2 and list(ds.species.values) == ["light", "heavy"]
    assert ds.attrs["sample_steps"] == st["every"] and ds.attrs["window_steps"] == st["nfreq"]
    # LAMMPS's dt is t_c/50 unrounded: 1006 steps are 0.10002, so the times are step-rounded
    assert ds.attrs["time_coordinates"].startswith("step-rounded")
    np.testing.assert_allclose(ds.time_bounds.values,
                               np.array([[0, 1], [1, 2]]) * st["nfreq"] * st["dt"], rtol=1e-12)
    np.testing.assert_array_equal(ds.fraction.values, [0.5, 0.5])
    np.testing.assert_array_equal(ds.mass.values, [1.0, 3.0])  # checked against rmass
    assert ds.attrs["n_particles"] == 200 and ds.attrs["box_x"] == 5.0
    assert {"msd_y", "kinetic_energy_rotational", "granular_temperature"} <= set(ds.data_vars)
    com = read_com(str(wd))
    np.testing.assert_allclose(ds.time.values, com["time"], rtol=1e-12)
    for name in ("light", "heavy"):
        # com.txt prints 6 significant digits
        np.testing.assert_allclose(ds.center_of_mass_y.sel(species=name).values,
                                   com["com_" + name], rtol=1e-5)
    status = json.loads((wd / "status.json").read_text())
    assert status["dump"] == "dump/dump.*.gz"


def test_per_pair_materials_are_refused_before_lammps_starts(tmp_path):
    # the script writes one pair_coeff for every type pair: a base material would be dropped
    with pytest.raises(ValueError, match="one pair_coeff for every type pair"):
        run_seed(7, str(tmp_path), 1, (*TINY, "contact.materials={base={friction=1.0}}"))
    assert not any(tmp_path.iterdir())
