"""``python -m analysis.report RESULTS_DIR --out REPORT_DIR``: the command line."""
from __future__ import annotations

import argparse
import math
import os
import sys

from .. import defaults, timescale
from .. import segregation as sg
from .published import NA
from .definitions import DEFINITIONS
from .rendering import ReportError, build_report, make_options


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m analysis.report",
                                description="Regenerate the study's tables and figures from "
                                            "the runs under RESULTS_DIR.")
    p.add_argument("results_dir", metavar="RESULTS_DIR",
                   help="directory searched recursively for run directories (profiles.nc)")
    p.add_argument("--out", required=True, metavar="REPORT_DIR",
                   help="where report.md, tables.json and figures/ are written")
    p.add_argument("--bin-width", type=float, default=0.02,
                   help="f_j bin width for S_D and quadratic fits (default 0.02, the study's)")
    p.add_argument("--b", type=_b_arg, default=defaults.B,
                   help="b in D = b shear_rate d^2: 'measured' (default: each run's own, from "
                        "its MSD) or a number, e.g. 0.041 (the study's)")
    p.add_argument("--derivative", choices=["central", "forward"], default=defaults.DERIVATIVE,
                   help="shear rate and df/dy: central (default, at the strip centres) or "
                        "forward (the study's, half a strip off)")
    p.add_argument("--min-particles", type=float, default=sg.MIN_PARTICLES,
                   help="floor of the diffusional correction: particles of the species per "
                        f"strip (default {sg.MIN_PARTICLES:g}; 0 switches it off)")
    p.add_argument("--dilation", choices=list(timescale.DILATION_METHODS),
                   default=defaults.DILATION,
                   help="start of the centre-of-mass fits (default mixture-plateau)")
    p.add_argument("--definitions", choices=list(DEFINITIONS), default="ours",
                   help="study: analyse a second time with the study's definitions (t0 where "
                        "the heavy species' centre of mass starts to fall, forward "
                        "differences, v_seg averaged over 100 time units per strip, b = "
                        "0.041, in-sample fits) and show each value beside ours")
    p.add_argument("--calibrated", metavar="RUNS_DIR", default=None,
                   help="runs of a second material (chosen to match the study's flow): "
                        "analysed with the same options and shown beside ours as a "
                        "'(calibrated material)' column, tallied apart")
    p.add_argument("--in-sample", action="store_true",
                   help="fit the empirical laws on all compositions, including the one "
                        "predicted (default: leave that composition out)")
    return p



def _b_arg(text: str):
    if text == "measured":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    return v



def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        make_options(args.bin_width, args.b, args.derivative, args.min_particles, args.dilation)
    except ValueError as e:  # before any compute
        print(f"analysis.report: {e}", file=sys.stderr)
        return 2
    try:
        doc = build_report(args.results_dir, args.out, bin_width=args.bin_width, b=args.b,
                           derivative=args.derivative, min_particles=args.min_particles,
                           dilation=args.dilation, out_of_sample=not args.in_sample,
                           definitions=args.definitions, calibrated=args.calibrated)
    except ReportError as e:
        print(f"analysis.report: {e}", file=sys.stderr)
        return 2
    n_na = sum(1 for t in doc["tables"].values() for r in t["rows"]
               if str(r.get("notes") or "").startswith(NA))
    print(f"analysis.report: {doc['n_runs']} run(s), {doc['n_groups']} group(s) -> "
          f"{os.path.join(args.out, 'report.md')} ({len(doc['tables'])} tables, "
          f"{sum(len(t['figures']) for t in doc['tables'].values())} figures, "
          f"{n_na} 'not available' rows)")
    return 0
