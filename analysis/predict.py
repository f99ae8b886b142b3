"""Quick steady-profile predictions from the command line.

    python -m analysis.predict --model {linear,quadratic,particle-force} --densities 1,3
        --fractions 0.5,0.5 --height 24 --points 25 [--b 0.041] [--cd 0.021]
        [--quadratic A_LH,B_LH,A_HL,B_HL] [--theta 25] [--drag 2.5]

prints CSV: a header ``y,s0,s1,...`` and one row per point, y from 0 to the height.  For N
species ``--quadratic`` lists A_ij,B_ij for all ordered pairs (i, j), i != j, row-major.
"""
from __future__ import annotations

import argparse
import sys

from .continuum import linear_profile, particle_force_profile, quadratic_profile
from .continuum.solve import CLOSURES, ConvergenceError


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")


def build_parser():
    p = argparse.ArgumentParser(prog="python -m analysis.predict",
                                description="Steady concentration profiles in a periodic chute.")
    p.add_argument("--model", required=True, choices=["linear", "quadratic", "particle-force"])
    p.add_argument("--densities", required=True, type=_floats,
                   help="relative densities, comma separated, e.g. 1,3")
    p.add_argument("--fractions", required=True, type=_floats,
                   help="total fractions, comma separated, summing to 1")
    p.add_argument("--height", required=True, type=float, help="layer height H in d")
    p.add_argument("--points", required=True, type=int, help="number of y points (0..H)")
    p.add_argument("--b", type=float, default=0.041, help="D = b shear_rate d^2 (default 0.041)")
    p.add_argument("--cd", type=float, default=0.021,
                   help="C_D of the linear model, S_D = C_D d ln(rho_j/rho_i) (default 0.021)")
    p.add_argument("--quadratic", type=_floats, default=None,
                   help="A_ij,B_ij for the ordered pairs (i, j), i != j, row-major")
    p.add_argument("--closure", choices=CLOSURES, default="auto",
                   help="how the species' fluxes close: volume-mean referencing, or the last "
                        "species from 1 - sum of the others (drop-last, the study's); auto: "
                        "volume-mean where the fluxes sum to zero identically, else drop-last")
    p.add_argument("--theta", type=float, default=25.0, help="inclination, degrees (default 25)")
    p.add_argument("--drag", type=float, default=2.5,
                   help="drag coefficient c of the particle force-based model (default 2.5)")
    return p


def predict(args):
    common = dict(densities=args.densities, fractions=args.fractions, height=args.height,
                  points=args.points, b=args.b)
    if args.model != "particle-force":
        common["closure"] = args.closure
    if args.model == "linear":
        return linear_profile(c_d=args.cd, **common)
    if args.model == "quadratic":
        if args.quadratic is None:
            raise ValueError("--quadratic is required for --model quadratic "
                             "(A_ij,B_ij for all ordered pairs i != j, row-major)")
        return quadratic_profile(coefficients=args.quadratic, **common)
    return particle_force_profile(theta=args.theta, drag=args.drag, **common)


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        ds = predict(args)
    except (ValueError, ConvergenceError) as e:
        parser.error(str(e))
    f = ds["concentration"].values
    names = [str(s) for s in ds["species"].values]
    out = [",".join(["y"] + names)]
    for yv, row in zip(ds["y"].values, f):
        out.append(",".join([repr(float(yv))] + [repr(float(v)) for v in row]))
    sys.stdout.write("\n".join(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
