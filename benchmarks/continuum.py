"""Wall time per continuum prediction vs the mass-constraint error reached, against the study's
own method (step the base value f_i(0) by 1e-5 until the constraint error is below 1e-4).

    python benchmarks/continuum.py [--repeats 5]

Prints a Markdown table and writes benchmarks/results/continuum.json.

Ours: analysis.continuum (root finder on the base logits, error driven to <= 1e-10).
Baseline (Kumawat, Sahu & Tripathi, Algorithm 1): start from f_i(0) = f_i^T, integrate the N-1
equations in f with an ode45-like integrator (RK45, rtol 1e-3, atol 1e-6, MATLAB's defaults),
mass integral by the trapezoid rule on a 0.1 d grid, and move every f_i(0) by +-1e-5 per
iteration until sqrt(sum_i err_i^2) < 1e-4.  Running 10^4 - 10^5 iterations per prediction is
impractical here, so the baseline time is the measured median time of one iteration times the
number of iterations: exact for binary mixtures (the path f0 = f^T +- k 1e-5 is deterministic and
its residual is monotone in k, so the stopping k is found by bisection with the baseline's own
forward solver), a lower bound max_i |f_i0* - f_i^T|/1e-5 for ternary ones (the stepping may need
more, or oscillate).  The error the baseline really reaches is then evaluated with our accurate
evaluator at its final f(0).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from analysis import continuum  # noqa: E402
from analysis.continuum import quadratic as Q  # noqa: E402
from analysis.continuum.particle_force import _t_quadrature  # noqa: E402
from analysis.continuum.solve import integrate_shear_scaled  # noqa: E402
from analysis.rheology import steady_flow_state  # noqa: E402

H = 24.0
B_DIFF = 0.041
STEP = 1e-5
TOL_STUDY = 1e-4


def ternary_quadratic(rho):
    """Illustrative flux-consistent ternary coefficients: for each pair i lighter than j,
    A_ij = 0.082 s, B_ij = -0.054 s with s = ln(rho_j/rho_i)/ln 3 (the study's rho = 3 light-species
    values scaled), and the mirror pair A_ji = -(A_ij + B_ij), B_ji = B_ij.  With such pairs the
    study's drop-last closure stays regular (the three-body flux carries a factor f_N)."""
    n = len(rho)
    A = np.zeros((n, n))
    B = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if rho[i] < rho[j]:
                s = np.log(rho[j] / rho[i]) / np.log(3.0)
                A[i, j], B[i, j] = 0.082 * s, -0.054 * s
                A[j, i], B[j, i] = -(A[i, j] + B[i, j]), B[i, j]
    return Q.flatten_coefficients(A, B)


CASES = [
    ("binary", "linear", [1.0, 1.5], [0.5, 0.5], {}),
    ("binary", "quadratic", [1.0, 1.5], [0.5, 0.5],
     {"coefficients": [0.022, -0.013, -0.001, -0.026]}),
    ("binary", "linear", [1.0, 3.0], [0.5, 0.5], {}),
    ("binary", "quadratic", [1.0, 3.0], [0.5, 0.5],
     {"coefficients": [0.082, -0.054, -0.003, -0.083]}),
    ("binary", "particle-force", [1.0, 3.0], [0.5, 0.5], {}),
    ("ternary", "linear", [1.0, 2.0, 3.0], [1 / 3, 1 / 3, 1 / 3], {}),
    ("ternary", "quadratic", [1.0, 2.0, 3.0], [1 / 3, 1 / 3, 1 / 3],
     {"coefficients": ternary_quadratic([1.0, 2.0, 3.0]), "closure": "drop-last"}),
    ("ternary", "particle-force", [1.0, 2.0, 3.0], [1 / 3, 1 / 3, 1 / 3], {}),
]


def w_function(model, rho, kw):
    rho = np.asarray(rho)
    n = rho.size
    if model == "linear":
        S = continuum.segregation_length_matrix(rho, 0.021)
        return lambda f: S @ f
    if model == "quadratic":
        A, B = Q.coefficient_matrices(kw["coefficients"], n)
        return lambda f: A @ f + B @ (f * f)  # d = 1
    I, phi = steady_flow_state(25.0)
    th = np.radians(25.0)
    return lambda f, Pi: -(rho - f @ rho) / (6.0 * 2.5 * np.tan(th) * Pi)


def baseline_mean(model, rho, fT, kw, f0_head):
    """The study's forward step: ode45-like solve of the N-1 equations, trapezoid integral."""
    rho = np.asarray(rho)
    n = rho.size
    w = w_function(model, rho, kw)
    grid = np.linspace(0.0, H, 241)
    if model != "particle-force":
        def rhs(y, fh):
            f = np.append(fh, 1.0 - fh.sum())
            return fh * w(f)[:-1] / B_DIFF
        y0 = np.asarray(f0_head, float)
        ygrid = grid
    else:
        I, phi = steady_flow_state(25.0)
        # Pi(0) = phi H sum f^T rho holds once the constraints hold; the singular surface is
        # approached to within 0.05 d only.
        def rhs(y, s):
            fh, Pi = s[:-1], s[-1]
            f = np.append(fh, 1.0 - fh.sum())
            return np.append(fh * w(f, max(Pi, 1e-12))[:-1] / B_DIFF,
                             -phi * (f @ rho))
        y0 = np.append(np.asarray(f0_head, float), phi * H * (np.asarray(fT) @ rho))
        ygrid = grid[grid <= H - 0.05]
    sol = solve_ivp(rhs, (0.0, ygrid[-1]), y0, method="RK45", rtol=1e-3, atol=1e-6,
                    t_eval=ygrid)
    fh = sol.y[: n - 1]
    # the un-integrated top sliver (particle force model) is filled with the last value
    tail = (H - sol.t[-1]) * fh[:, -1]
    return (np.trapezoid(fh, sol.t, axis=1) + tail) / H


def accurate_error(model, rho, fT, kw, f0):
    """Our high-accuracy evaluation of max_i |mean_i - f_i^T| at a given base composition."""
    rho = np.asarray(rho)
    f0 = np.asarray(f0, float)
    if np.any(f0 <= 0):
        return float("nan")
    if model == "particle-force":
        I, phi = steady_flow_state(25.0)
        kappa = 1.0 / (6.0 * 2.5 * B_DIFF * np.tan(np.radians(25.0)) * phi)
        _, sums = _t_quadrature(np.log(f0), rho / rho.min(), kappa)
        tot = sums.sum(axis=0)
        m = tot[1:1 + rho.size] / tot[0]
    else:
        w = w_function(model, rho, kw)
        sol = integrate_shear_scaled(w, np.log(f0), H, B_DIFF, "drop-last")
        m = sol.y[rho.size:2 * rho.size, -1] / H
    return float(np.max(np.abs(m - np.asarray(fT))))


def ours(model, rho, fT, kw, repeats):
    times = []
    ds = None
    for _ in range(repeats):
        t = time.perf_counter()
        ds = continuum.MODELS[model](densities=rho, fractions=fT, height=H, points=25, **kw)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(ds.attrs["mass_constraint_error"]), \
        ds["base_concentration"].values


def baseline(kind, model, rho, fT, kw, f0_star, repeats):
    fT = np.asarray(fT)
    f_init = fT[:-1].copy()
    # time of one stepping iteration (one forward solve + update), median over a few
    ts = []
    for k in range(max(10, 3 * repeats)):
        t = time.perf_counter()
        m = baseline_mean(model, rho, fT, kw, f_init + 1e-5 * k * np.sign(f0_star[:-1] - f_init))
        _ = np.sqrt(np.sum((m - fT[:-1]) ** 2)) < TOL_STUDY
        ts.append(time.perf_counter() - t)
    t_step = float(np.median(ts))
    out = {"time_per_iteration_s": t_step}
    if kind == "binary":
        s = np.sign(f0_star[0] - f_init[0])
        r = lambda k: baseline_mean(model, rho, fT, kw, f_init + s * k * STEP)[0] - fT[0]
        r0 = r(0)
        sgn = np.sign(r0)
        # residual is monotone along the path: first k with sgn*r(k) < TOL (bisection)
        lo, hi = 0, 1
        k_max = int(np.floor((f_init[0] if s < 0 else 1.0 - f_init[0]) / STEP)) - 1
        while hi < k_max and sgn * r(hi) >= TOL_STUDY:
            lo, hi = hi, min(hi * 2, k_max)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if sgn * r(mid) >= TOL_STUDY:
                lo = mid
            else:
                hi = mid
        k_stop = hi
        converges = abs(r(k_stop)) < TOL_STUDY
        f0_b = np.append(f_init + s * k_stop * STEP, 0.0)
        f0_b[-1] = 1.0 - f0_b[:-1].sum()
        out.update({"iterations": int(k_stop), "iterations_exact": True,
                    "converges": bool(converges),
                    "own_error_estimate": float(abs(r(k_stop))),
                    "true_error": accurate_error(model, rho, fT, kw, f0_b),
                    "time_s": t_step * k_stop if converges else float("inf")})
    else:
        k_min = int(np.ceil(np.max(np.abs(f0_star[:-1] - f_init)) / STEP))
        out.update({"iterations": k_min, "iterations_exact": False, "converges": None,
                    "own_error_estimate": None, "true_error": None,
                    "time_s": t_step * k_min})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "continuum.json"))
    args = ap.parse_args(argv)
    rows = []
    for kind, model, rho, fT, kw in CASES:
        continuum.MODELS[model](densities=rho, fractions=fT, height=H, points=25, **kw)  # warm
        t_ours, err, f0 = ours(model, rho, fT, kw, args.repeats)
        base = baseline(kind, model, rho, fT, kw, f0, args.repeats)
        rows.append({"mixture": kind, "model": model, "densities": rho, "fractions": fT,
                     "ours_time_s": t_ours, "ours_mass_error": err,
                     "baseline": base,
                     "ratio_baseline_over_ours": base["time_s"] / t_ours})
        print(f"done {kind} {model}", file=sys.stderr)
    lines = ["| mixture | densities | model | ours: time [s] | ours: error | study's method: iterations "
             "| time/iter [s] | time [s] | its own error | true error | ratio |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = r["baseline"]
        it = f"{b['iterations']}" + ("" if b["iterations_exact"] else " (lower bound)")
        fmt = lambda v: "n/a" if v is None else f"{v:.2e}"
        dens = ":".join(f"{v:g}" for v in r["densities"])
        lines.append(f"| {r['mixture']} | {dens} | {r['model']} | {r['ours_time_s']:.3f} | "
                     f"{r['ours_mass_error']:.1e} | {it} | {b['time_per_iteration_s']:.4f} | "
                     f"{b['time_s']:.1f}{'' if b['iterations_exact'] else ' (>=)'} | "
                     f"{fmt(b['own_error_estimate'])} | {fmt(b['true_error'])} | "
                     f"{r['ratio_baseline_over_ours']:.0f}{'' if b['iterations_exact'] else ' (>=)'} |")
    table = "\n".join(lines)
    print(table)
    meta = {"python": sys.version.split()[0], "machine": platform.machine(),
            "processor": platform.processor(), "repeats": args.repeats,
            "timing": "median wall time; baseline = median time per iteration x iterations",
            "height": H, "b": B_DIFF, "theta_deg": 25.0, "drag": 2.5, "c_d": 0.021}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"meta": meta, "rows": rows, "table": table}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
