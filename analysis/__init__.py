"""Analysis of taichi-chute Datasets: the science of density segregation in chute flows.

Everything here depends only on the Dataset schema of ``docs/dataset.md`` (xarray objects);
nothing imports Taichi or the engine.  Modules:

profiles      concentration, mixture velocity, shear rate, gradients
segregation   segregation/diffusional velocities, time windows, pooling and binning
timescale     centre-of-mass fits (t0, tau) and the mixture time scale
diffusivity   D(y) from the MSD, fit of b in D = b shear_rate d^2, D from tagged halves mixing
fits          S_D, C_D, quadratic (A_ij, B_ij) per species or flux-consistent
rheology      mu(I), phi(I) from monodisperse runs
calibration   drag coefficient c of the particle force-based model from a DEM run
continuum     steady N-species profiles: linear, quadratic, particle force-based
compare       RMSD of predictions against DEM profiles
figures       the study's figure types (matplotlib, return the Figure)
synthetic     synthetic Datasets with known parameters (tests, notebook)
predict       ``python -m analysis.predict`` command line
report        ``python -m analysis.report``: the study's tables and figures from a results directory
"""
from . import profiles, segregation, timescale, diffusivity, fits, rheology  # noqa: F401
from . import continuum, compare  # noqa: F401

__all__ = [
    "profiles", "segregation", "timescale", "diffusivity", "fits", "rheology",
    "continuum", "compare",
]
