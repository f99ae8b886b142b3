r"""What each analysis choice of the report does to its numbers, one choice at a time.

    python -m analysis.report.effects RESULTS_DIR --out REPORT_DIR

rebuilds the report (:func:`analysis.report.build_report`) from the same runs with the analysis
choices switched on one after another, starting from the first version's (the study's b = 0.041,
forward differences, no floor on the diffusional correction, t0 at the maximum of the sinking
species, empirical laws fitted in-sample), and writes ``effects.md`` / ``effects.json``: per step
the pooled S_D (rho = 3, t_f = 2 tau), C_D (2 tau), the pooled quadratic parameters at rho = 3,
the light-species RMSD of every run and model, and tau_L, tau_H of every run.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from .rendering import ReportError, build_report
from .. import segregation as sg

#: Cumulative steps: (label, build_report keyword arguments).
STEPS = [
    ("first version (study's choices)", dict(b=0.041, derivative="forward", min_particles=0.0,
                                             dilation="sinking-maximum", out_of_sample=False)),
    ("+ a. floor on the diffusional correction", dict(min_particles=sg.MIN_PARTICLES)),
    ("+ b. measured b", dict(b="measured")),
    ("+ c. central differences", dict(derivative="central")),
    ("+ d. leave-one-composition-out predictions", dict(out_of_sample=True)),
    ("+ e. t0 after the bed's dilation", dict(dilation="mixture-plateau")),
]


def _cell(row, key):
    c = row.get(key)
    return c.get("value") if isinstance(c, dict) else c


def summarise(doc):
    """The headline numbers of one tables.json document."""
    T = doc["tables"]
    out = {"S_D": {}, "C_D": None, "quadratic": {}, "rmsd": {}, "tau": {}}
    for r in T["segregation_length"]["rows"]:
        if r["family"] == "rho=3 theta=25 mixed" and str(r["scope"]).startswith("pooled") \
                and r["t_f"] == 2.0:
            out["S_D"] = {k: _cell(r, k) for k in ("S_D_light", "S_D_heavy", "S_D_mean")}
    for r in T["c_d"]["rows"]:
        # rows of one composition (newer reports) sit beside the pooled C_D: take the pooled
        if r["t_f"] == 2.0 and r["theta"] == 25.0 and r.get("c_d_published") is not None:
            out["C_D"] = _cell(r, "c_d")
    for r in T["quadratic"]["rows"]:
        if r["family"] == "rho=3 theta=25 mixed" and str(r["scope"]).startswith("pooled") \
                and r["mode"] == "per-species" and _cell(r, "A_LH") is not None:
            out["quadratic"] = {k: _cell(r, k) for k in ("A_LH", "B_LH", "A_HL", "B_HL")}
    for r in T["rmsd"]["rows"]:
        out["rmsd"][r["group"]] = {m: _cell(r, m) for m in ("linear", "quadratic",
                                                             "particle_force")}
    for r in T["timescale"]["rows"]:
        if r["species"] in ("light", "heavy") and _cell(r, "tau") is not None:
            out["tau"].setdefault(r["group"], {})[r["species"]] = _cell(r, "tau")
    return out


def _f(v, fmt="{:.4f}"):
    return "n/a" if v is None else fmt.format(v)


def markdown(results):
    lines = ["# Effect of each analysis choice on the report", "",
             "Cumulative: each row adds one choice to the row above (`python -m "
             "analysis.report.effects`). S_D: rho = 3 pooled over f_L = 0.2, 0.5, 0.8, "
             "t0 <= t <= 2 tau; C_D at 2 tau; A, B: rho = 3 pooled, per-species.", "",
             "| step | S_D,L | S_D,H | mean abs S_D | C_D | A_LH | B_LH | A_HL | B_HL |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, s in results:
        q = s["quadratic"]
        lines.append(f"| {label} | " + " | ".join(
            [_f(s["S_D"].get(k)) for k in ("S_D_light", "S_D_heavy", "S_D_mean")]
            + [_f(s["C_D"])] + [_f(q.get(k), "{:.3f}") for k in ("A_LH", "B_LH", "A_HL",
                                                                  "B_HL")]) + " |")
    groups = list(results[0][1]["rmsd"])
    lines += ["", "Light-species RMSD (linear / quadratic / particle force):", "",
              "| step | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for label, s in results:
        cells = []
        for g in groups:
            r = s["rmsd"].get(g, {})
            cells.append(" / ".join(_f(r.get(m), "{:.3f}") for m in ("linear", "quadratic",
                                                                     "particle_force")))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    groups = list(results[0][1]["tau"])
    lines += ["", "tau_L / tau_H [sqrt(d/g)]:", "",
              "| step | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for label, s in results:
        lines.append(f"| {label} | " + " | ".join(
            f"{_f(s['tau'].get(g, {}).get('light'), '{:.0f}')} / "
            f"{_f(s['tau'].get(g, {}).get('heavy'), '{:.0f}')}" for g in groups) + " |")
    return "\n".join(lines) + "\n"


def run(results_dir, out_dir, steps=STEPS):
    kw, results = {}, []
    for label, change in steps:
        kw.update(change)
        with tempfile.TemporaryDirectory() as tmp:
            doc = build_report(results_dir, tmp, **kw)
        results.append((label, summarise(doc)))
        print(f"analysis.report.effects: {label}", file=sys.stderr)
    os.makedirs(out_dir, exist_ok=True)
    for name, text in (("effects.md", markdown(results)),
                       ("effects.json", json.dumps([{"step": l, **s} for l, s in results],
                                                   indent=1) + "\n")):
        tmp = os.path.join(out_dir, name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, os.path.join(out_dir, name))
    return results


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m analysis.report.effects",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("results_dir", metavar="RESULTS_DIR")
    p.add_argument("--out", required=True, metavar="DIR")
    a = p.parse_args(argv)
    try:
        run(a.results_dir, a.out)
    except ReportError as e:
        print(f"analysis.report.effects: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
