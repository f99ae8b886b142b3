"""Steady continuum predictions of N-species density segregation in a periodic chute.

Three models (linear, quadratic, particle force-based) share one N-species machinery in
:mod:`analysis.continuum.solve`.  Every prediction returns an ``xarray.Dataset`` over
(y, species) directly comparable with DEM profiles.
"""
from .linear import (binary_closed_form, binary_mean, linear_profile, replicator_closed_form,
                     segregation_length_matrix)
from .quadratic import (binary_implicit_profile, binary_implicit_y, coefficient_matrices,
                        flatten_coefficients, net_volume_flux, quadratic_profile,
                        shear_scaled_velocity)
from .particle_force import particle_force_profile
from .solve import ConvergenceError
from ._common import mass_constraint_error

MODELS = {"linear": linear_profile, "quadratic": quadratic_profile,
          "particle-force": particle_force_profile}

__all__ = ["linear_profile", "quadratic_profile", "particle_force_profile", "binary_closed_form",
           "binary_mean", "replicator_closed_form", "segregation_length_matrix",
           "binary_implicit_profile", "binary_implicit_y", "coefficient_matrices",
           "flatten_coefficients", "net_volume_flux", "shear_scaled_velocity",
           "ConvergenceError", "mass_constraint_error", "MODELS"]
