r"""Empirical segregation parameters with uncertainties.

Linear model:     :math:`v_{seg,i}/\dot\gamma = S_D(i,j) f_j`, :math:`S_D(i,j) = C_D d\ln(\rho_j/\rho_i)`.
Quadratic model:  :math:`v_{seg,i}/\dot\gamma = d f_j (A_{ij} + B_{ij} f_j)`.

Every fit is ordinary least squares; standard errors come from the heteroscedasticity-consistent
(HC1) covariance :math:`\frac{n}{n-p}(X^TX)^{-1}X^T\mathrm{diag}(r^2)X(X^TX)^{-1}`, because the
scatter of :math:`v_{seg}/\dot\gamma` grows where the shear rate is small.
Input is either a sample set (:func:`analysis.segregation.scaled_segregation_samples`, fitted
point by point) or a binned set (:func:`analysis.segregation.bin_by_concentration`, fitted to
the bin means as in the study, at the mean f_j of each bin).
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from . import _checks


def _per_species(data, min_count=1):
    out = {}
    if "sample" in data.dims:
        sp = data["species"].values
        # Samples below the floor of the diffusional correction carry NaN and dropped = 1.
        keep = np.isfinite(data["scaled_segregation_velocity"].values)
        if "dropped" in data:
            keep &= data["dropped"].values == 0
        for s in dict.fromkeys(sp.tolist()):
            m = (sp == s) & keep
            out[s] = (data["concentration_other"].values[m],
                      data["scaled_segregation_velocity"].values[m])
    elif "concentration_bin" in data.dims:
        for s in data["species"].values.tolist():
            row = data.sel(species=s)
            x = row["concentration_other_mean"].values
            y = row["scaled_segregation_velocity"].values
            ok = np.isfinite(x) & np.isfinite(y) & (row["count"].values >= min_count)
            out[s] = (x[ok], y[ok])
    else:
        raise ValueError("data must be a sample set (dim 'sample') or a binned set "
                         "(dim 'concentration_bin')")
    return out


def _ols(X, y):
    """Least squares with heteroscedasticity-consistent (HC1 sandwich) covariance.

    v_seg/shear_rate has a noise that grows where the shear rate is small (near the free
    surface), so the textbook s^2 (X^T X)^-1 would misstate the uncertainty of pooled data.
    """
    n, p = X.shape
    if n <= p:
        raise ValueError(f"need more than {p} points for the fit, got {n}")
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    XtXi = np.linalg.inv(X.T @ X)
    meat = (X * (r * r)[:, None]).T @ X
    cov = n / (n - p) * XtXi @ meat @ XtXi
    return coef, cov, n


def fit_segregation_length(data, min_count=1):
    r"""Slope :math:`S_D` of :math:`v_{seg,i}/\dot\gamma = S_D f_j` through the origin, per species.

    Returns
    -------
    xarray.Dataset
        (species,) ``segregation_length`` (S_D, units d), ``segregation_length_stderr``, ``n``.
    """
    per = _per_species(data, min_count)
    names, S, se, n = [], [], [], []
    for s, (x, y) in per.items():
        coef, cov, k = _ols(x[:, None], y)
        names.append(s)
        S.append(coef[0])
        se.append(np.sqrt(cov[0, 0]))
        n.append(k)
    return xr.Dataset({"segregation_length": ("species", S, {"units": "d"}),
                       "segregation_length_stderr": ("species", se, {"units": "d"}),
                       "n": ("species", n)},
                      coords={"species": names},
                      attrs={"model": "v_seg,i/shear_rate = S_D f_j", **data.attrs})


def fit_cd(segregation_length, log_density_ratio, stderr=None, d=1.0):
    r"""C_D from :math:`S_D(i,j)/d = C_D\ln(\rho_j/\rho_i)` across runs (through the origin).

    Parameters
    ----------
    segregation_length : array-like
        S_D values (e.g. of the light species, or sign-adjusted means) for several density ratios.
    log_density_ratio : array-like
        :math:`\ln(\rho_j/\rho_i)` for each value.
    stderr : array-like, optional
        Standard errors of S_D; used as weights 1/stderr^2.

    Returns
    -------
    xarray.Dataset
        ``c_d``, ``c_d_stderr``.
    """
    S = np.asarray(segregation_length, dtype=float).ravel() / d
    x = np.asarray(log_density_ratio, dtype=float).ravel()
    if S.shape != x.shape or S.size < 2:
        raise ValueError("segregation_length and log_density_ratio must have the same length >= 2")
    w = np.ones_like(S) if stderr is None else 1.0 / np.asarray(stderr, dtype=float).ravel() ** 2
    c = float(np.sum(w * x * S) / np.sum(w * x * x))
    r = S - c * x
    s2 = float(np.sum(w * r * r) / (S.size - 1))
    se = float(np.sqrt(s2 / np.sum(w * x * x)))
    return xr.Dataset({"c_d": ((), c), "c_d_stderr": ((), se), "n": ((), S.size)},
                      attrs={"model": "S_D(i,j)/d = C_D ln(rho_j/rho_i)",
                             "weighted": int(stderr is not None)})


def fit_quadratic(data, mode="per-species", d=1.0, species=None, min_count=1):
    r"""Quadratic coefficients :math:`A_{ij}, B_{ij}` with standard errors.

    mode="per-species": each species' own fit of :math:`v_{seg,i}/\dot\gamma = d f_j(A_{ij}+B_{ij}f_j)`
    (the study's way).
    mode="consistent": one pair (A_ij, B_ij) per unordered pair fitted to both species' data,
    with the mirror pair :math:`A_{ji} = -(A_{ij}+B_{ij})`, :math:`B_{ji} = B_{ij}` so that the
    net volume flux :math:`f_i v_{seg,i} + f_j v_{seg,j}` vanishes for every f (binary data only).

    Parameters
    ----------
    species : (str, str), optional
        (i, j) order for mode="consistent" (default: order in the data).

    Returns
    -------
    xarray.Dataset
        (species,) ``A``, ``B``, ``A_stderr``, ``B_stderr``, ``AB_covariance``, ``partner``;
        attrs ``mode``, ``closure`` ("volume-mean" for the consistent mode).
    """
    _checks.choice("mode", mode, ("per-species", "consistent"))
    per = _per_species(data, min_count)
    names = list(per)
    if mode == "per-species":
        A, B, sa, sb, cab = [], [], [], [], []
        for s in names:
            x, y = per[s]
            coef, cov, _ = _ols(d * np.column_stack([x, x * x]), y)
            A.append(coef[0]); B.append(coef[1])
            sa.append(np.sqrt(cov[0, 0])); sb.append(np.sqrt(cov[1, 1])); cab.append(cov[0, 1])
        partner = [names[1 - k] if len(names) == 2 else "others" for k in range(len(names))]
        attrs = {"mode": mode}
    else:
        if len(names) != 2:
            raise ValueError(f"mode='consistent' needs binary data (2 species), got {names}")
        i, j = species if species is not None else names
        if {i, j} != set(names):
            raise ValueError(f"species must name the two species {names}, got {species!r}")
        xi, yi = per[i]
        xj, yj = per[j]  # xj = f_i for species j's samples
        X = np.vstack([np.column_stack([xi, xi * xi]),
                       np.column_stack([-xj, xj * xj - xj])]) * d
        coef, cov, _ = _ols(X, np.concatenate([yi, yj]))
        a, bq = coef
        # Mirror pair and its covariance: (A_ji, B_ji) = M (A_ij, B_ij), M = [[-1,-1],[0,1]].
        M = np.array([[-1.0, -1.0], [0.0, 1.0]])
        cov_m = M @ cov @ M.T
        names = [i, j]
        A, B = [a, -(a + bq)], [bq, bq]
        sa = [np.sqrt(cov[0, 0]), np.sqrt(cov_m[0, 0])]
        sb = [np.sqrt(cov[1, 1]), np.sqrt(cov_m[1, 1])]
        cab = [cov[0, 1], cov_m[0, 1]]
        partner = [j, i]
        attrs = {"mode": mode, "closure": "volume-mean",
                 "mirror": "A_ji = -(A_ij + B_ij), B_ji = B_ij"}
    return xr.Dataset({"A": ("species", A), "B": ("species", B),
                       "A_stderr": ("species", sa), "B_stderr": ("species", sb),
                       "AB_covariance": ("species", cab)},
                      coords={"species": names, "partner": ("species", partner)},
                      attrs={"model": "v_seg,i/shear_rate = d f_j (A_ij + B_ij f_j)", **attrs})


def quadratic_coefficient_set(pair_fits, species):
    r"""Assemble N x N coefficient lists from binary fits, in the predict command-line order.

    Parameters
    ----------
    pair_fits : sequence of xarray.Dataset
        Outputs of :func:`fit_quadratic` for binary mixtures of the named species pairs.
    species : sequence of str
        Species order of the N-species mixture.

    Returns
    -------
    xarray.DataArray
        Flat ``A_01, B_01, A_02, B_02, ...`` over all ordered pairs (i, j), i != j, row-major;
        attrs ``closure`` = "volume-mean" when every pair is flux-consistent (the three-body net
        flux left for N >= 3 is then removed by volume-mean referencing), else "drop-last".
    """
    names = list(species)
    n = len(names)
    A = np.full((n, n), np.nan)
    B = np.full((n, n), np.nan)
    consistent = True
    for fit in pair_fits:
        consistent &= fit.attrs.get("mode") == "consistent"
        for s in fit["species"].values.tolist():
            p = str(fit["partner"].sel(species=s).values)
            if s in names and p in names:
                A[names.index(s), names.index(p)] = float(fit["A"].sel(species=s))
                B[names.index(s), names.index(p)] = float(fit["B"].sel(species=s))
    flat, labels = [], []
    for i in range(n):
        for j in range(n):
            if i != j:
                if not (np.isfinite(A[i, j]) and np.isfinite(B[i, j])):
                    raise ValueError(f"no fit gives A, B for pair ({names[i]}, {names[j]})")
                flat += [A[i, j], B[i, j]]
                labels += [f"A_{names[i]}_{names[j]}", f"B_{names[i]}_{names[j]}"]
    return xr.DataArray(flat, dims="coefficient", coords={"coefficient": labels},
                        attrs={"closure": "volume-mean" if consistent else "drop-last",
                               "order": "ordered pairs (i, j), i != j, row-major"})
