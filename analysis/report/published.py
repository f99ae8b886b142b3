"""The study's published values, and the lookups that pair a group with them.

Nothing of the report is imported here (discovery's groups take their default b from this
module): a lookup reads a group by its attributes only."""
from __future__ import annotations

import math
from typing import Any, Dict, Optional


_LN3 = math.log(3.0)



#: Everything the study prints that a table here can be compared with.  Numbers are copied from
#: the study's LaTeX source; the table each comes from is named beside it.  Only C_D is not
#: printed there (it is the slope of a figure): it is derived from Table 2 as S_D(rho=3)/ln 3.
PUBLISHED: Dict[str, Any] = {
    "source": ("S. Kumawat, V. K. Sahu & A. Tripathi, \"Comparison of empirical and particle "
               "force-based density segregation models\" (the tables and text named with each "
               "value below). Their DEM parameters may differ from ours: a sanity range, not "
               "numbers to hit."),
    "timescale": {
        "where": "Table 1 (tab:time-scale): rho = 3, theta = 25 deg, mixed start",
        "rho": 3.0, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"f_L": 0.2, "heavy": 1157.0, "light": 1237.0},
                 {"f_L": 0.5, "heavy": 799.0, "light": 916.0},
                 {"f_L": 0.8, "heavy": 478.0, "light": 599.0}],
        "mixture": "tau = (tau_H + tau_L)/2 (the study's definition)",
    },
    "segregation_length": {
        "where": ("Table 2 (tab:seg-length): |S_D| for t0 <= t <= t_f, rho = 3, theta = 25 deg, "
                  "mixed start, pooled over f_L = 0.2, 0.4, 0.5, 0.6, 0.8; mean = "
                  "(|S_D,L| + |S_D,H|)/2"),
        "rho": 3.0, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"t_f": 1.0, "heavy": 0.031, "light": 0.027, "mean": 0.029},
                 {"t_f": 1.5, "heavy": 0.027, "light": 0.025, "mean": 0.026},
                 {"t_f": 2.0, "heavy": 0.023, "light": 0.023, "mean": 0.023},
                 {"t_f": 2.5, "heavy": 0.020, "light": 0.022, "mean": 0.021}],
    },
    "c_d": {
        "where": ("derived: the study gives C_D only as the slope of its Fig. 5 (S_D/d against "
                  "ln rho, theta = 25 deg, mixed); here C_D = mean |S_D|(rho = 3)/ln 3 from "
                  "Table 2. Its text: C_D falls by about 23 % from t_f = tau to 3 tau; the "
                  "linear model uses the 2 tau value"),
        "theta": 25.0, "arrangement": "mixed",
        "rows": [{"t_f": 1.0, "c_d": round(0.029 / _LN3, 4)},
                 {"t_f": 1.5, "c_d": round(0.026 / _LN3, 4)},
                 {"t_f": 2.0, "c_d": round(0.023 / _LN3, 4)},
                 {"t_f": 2.5, "c_d": round(0.021 / _LN3, 4)}],
    },
    "quadratic": {
        "where": ("Table 3 (tab:Empriical_qua_theta_density): per-species fits of "
                  "v_seg,i/shear_rate = d f_j (A_ij + B_ij f_j), v_seg with the diffusional "
                  "correction, 2 tau <= t <= 4 tau, mixed start, pooled compositions"),
        "arrangement": "mixed",
        "rows": [{"rho": 1.5, "theta": 25.0, "A_LH": 0.022, "B_LH": -0.013, "A_HL": -0.001,
                  "B_HL": -0.026},
                 {"rho": 3.0, "theta": 25.0, "A_LH": 0.082, "B_LH": -0.054, "A_HL": -0.003,
                  "B_HL": -0.083},
                 {"rho": 3.0, "theta": 29.0, "A_LH": 0.047, "B_LH": -0.028, "A_HL": -0.004,
                  "B_HL": -0.057}],
    },
    "quadratic_heavy_by_composition": {
        "where": ("Table 4 (Table:Quad_parameters_DiffComp): heavy-species quadratic "
                  "parameters fitted per composition, rho = 1.5, theta = 25 deg"),
        "rho": 1.5, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"f_L": 0.2, "A_HL": 0.013, "B_HL": -0.132},
                 {"f_L": 0.4, "A_HL": 0.040, "B_HL": -0.123},
                 {"f_L": 0.5, "A_HL": 0.037, "B_HL": -0.101},
                 {"f_L": 0.6, "A_HL": 0.032, "B_HL": -0.084},
                 {"f_L": 0.8, "A_HL": 0.037, "B_HL": -0.070}],
    },
    "mean_diffusivity": {
        "where": ("appendix Table (table:Diffusivity-value): mean diffusivity D_avg of binary "
                  "mixtures; the table does not state rho (its appendix figure is rho = 3); "
                  "the study uses b = 0.041 in D = b shear_rate d^2"),
        "rho": 3.0, "arrangement": "mixed", "b": 0.041,
        "rows": [{"theta": 25.0, "f_L": 0.2, "D_avg": 0.0121},
                 {"theta": 25.0, "f_L": 0.4, "D_avg": 0.0114},
                 {"theta": 25.0, "f_L": 0.5, "D_avg": 0.0113},
                 {"theta": 25.0, "f_L": 0.6, "D_avg": 0.0114},
                 {"theta": 25.0, "f_L": 0.8, "D_avg": 0.0127},
                 {"theta": 29.0, "f_L": 0.2, "D_avg": 0.0361},
                 {"theta": 29.0, "f_L": 0.4, "D_avg": 0.0325},
                 {"theta": 29.0, "f_L": 0.5, "D_avg": 0.0321},
                 {"theta": 29.0, "f_L": 0.6, "D_avg": 0.0322},
                 {"theta": 29.0, "f_L": 0.8, "D_avg": 0.0345}],
    },
    "rmsd": {
        "where": ("text of section 5 (the RMSD curves of Fig. 10 are not tabulated): "
                  "light-species RMSD of the quadratic model, theta = 25 deg, mixed start"),
        "theta": 25.0, "arrangement": "mixed",
        "rows": [{"model": "quadratic", "rho": 1.5, "f_L": 0.2, "rmsd": 0.06,
                  "composition_specific": 0.05},
                 {"model": "quadratic", "rho": 1.5, "f_L": 0.5, "rmsd": 0.06,
                  "composition_specific": 0.04},
                 {"model": "quadratic", "rho": 1.5, "f_L": 0.8, "rmsd": 0.10,
                  "composition_specific": 0.03},
                 {"model": "quadratic", "rho": 3.0, "f_L": 0.8, "rmsd": 0.08,
                  "composition_specific": 0.02}],
        "qualitative": ("linear-model RMSD falls with f_L, quadratic-model RMSD rises with f_L; "
                        "particle force-based RMSD is the smallest at every rho and f_L"),
    },
}



T_F = (1.0, 1.5, 2.0, 2.5)          # observation times of Table 2, in units of tau



QUADRATIC_WINDOW = (2.0, 4.0)       # the study's steady data window, units of tau



STEADY_AFTER_TAU = 3.0              # t0 + 3 tau: 95 % of the relaxation is done
# the runner calls a flow steady when its last 5 windows are on a plateau (taichi_chute.steady):
# its steady_state_time is the end of that plateau, and the plateau's windows are steady too
RUNNER_PLATEAU_WINDOWS = 5
# ... but a plateau over 5 windows (100 time units) passes a slow tail: a bed started light near
# the base relaxes from an inverted state, twice the amplitude of the mixed case, and at 4 of its
# tau its centres of mass still climb ~0.07 d per 400 time units. The steady window is also held
# to the runner's plateau tolerance across its whole span: no species' centre of mass may change
# by more than STEADY_DRIFT_ATOL (d, a least-squares line over the window) from its start to its end
STEADY_DRIFT_ATOL = 0.05
# A start already close to its end state (heavy near the base) leaves its centres of mass only
# ~0.1 d to relax: the exponential fit then returns a tau set by the noise. Flag a fitted tau
# whose standard error exceeds this fraction of it.
TAU_REL_STDERR_FLAG = 0.2



CALIBRATION_CASE = ("3", 0.5, 25.0, "mixed")   # (rho, f_L, theta, arrangement) for the drag c



NA = "not available"



STUDY_B = 0.041                     # the study's b in D = b shear_rate d^2



def published_timescale(group) -> Dict[str, Optional[float]]:
    """The study's tau (Table 1) of a group (:class:`~analysis.report.discovery.Group`) per
    species and for the mixture; empty where the study has no such case."""
    P = PUBLISHED["timescale"]
    if not (group.binary and group.ratio_value == P["rho"] and group.theta == P["theta"]
            and group.arrangement == P["arrangement"]):
        return {}
    for row in P["rows"]:
        if abs(row["f_L"] - group.f_light) < 1e-6:
            return {group.light: row["light"], group.heavy: row["heavy"],
                    "mixture": 0.5 * (row["light"] + row["heavy"])}
    return {}



def published_sd(fam) -> Dict[float, Dict[str, float]]:
    """The study's S_D (Table 2) of a family, by t_f; empty where the study has no such family."""
    P = PUBLISHED["segregation_length"]
    if float(fam[0]) == P["rho"] and fam[1] == P["theta"] and fam[2] == P["arrangement"]:
        return {r["t_f"]: r for r in P["rows"]}
    return {}



def published_quadratic(fam, unit) -> Dict[str, float]:
    """The study's quadratic coefficients of a fit over the groups ``unit`` of family ``fam``:
    Table 3's for a pooled fit, Table 4's heavy-species ones for a single composition."""
    if fam[2] != PUBLISHED["quadratic"]["arrangement"]:
        return {}
    if len(unit) == 1:
        P = PUBLISHED["quadratic_heavy_by_composition"]
        if float(fam[0]) == P["rho"] and fam[1] == P["theta"]:
            for r in P["rows"]:
                if abs(r["f_L"] - unit[0].f_light) < 1e-6:
                    return {"A_HL": r["A_HL"], "B_HL": r["B_HL"], "where": "Table 4"}
        return {}
    for r in PUBLISHED["quadratic"]["rows"]:
        if float(fam[0]) == r["rho"] and fam[1] == r["theta"]:
            return {**r, "where": "Table 3"}
    return {}



def study_compositions(rho: float, theta: float) -> list:
    """The light fractions the study ran at this density ratio and angle, as far as its tables
    list them one by one (Table 1, Table 4, the appendix D_avg table); empty where none does."""
    out = set()
    for key in ("timescale", "quadratic_heavy_by_composition", "mean_diffusivity"):
        P = PUBLISHED[key]
        for r in P["rows"]:
            if float(r.get("rho", P.get("rho", -1))) == float(rho) and \
                    float(r.get("theta", P.get("theta", -1))) == float(theta):
                out.add(round(float(r["f_L"]), 6))
    return sorted(out)



def published_rmsd(g, key: str = "rmsd") -> Optional[float]:
    """The study's light-species quadratic RMSD of group g (a
    :class:`~analysis.report.discovery.Group`): ``rmsd`` with the parameters averaged
    over compositions, ``composition_specific`` with the composition's own."""
    P = PUBLISHED["rmsd"]
    if not (g.binary and g.theta == P["theta"] and g.arrangement == P["arrangement"]):
        return None
    for r in P["rows"]:
        if r["rho"] == g.ratio_value and abs(r["f_L"] - g.f_light) < 1e-6:
            return r.get(key)
    return None


#: The step of the last digit the study prints, per (table, column): a printed "0.06" stands
#: for 0.055..0.065, so half the step is the published value's own rounding. From the study's
#: LaTeX source: Table 1 in whole time units, Tables 2-4 to three decimals, Table S1 to four,
#: b = 0.041, the RMSDs of section 5 to two (0.10). C_D, derived here, is rounded to four.
PRINTED_STEP = {
    ("timescale", "tau"): 1.0,
    ("segregation_length", "S_D_light"): 1e-3, ("segregation_length", "S_D_heavy"): 1e-3,
    ("segregation_length", "S_D_mean"): 1e-3,
    ("c_d", "c_d"): 1e-4,
    ("quadratic", "A_LH"): 1e-3, ("quadratic", "B_LH"): 1e-3, ("quadratic", "A_HL"): 1e-3,
    ("quadratic", "B_HL"): 1e-3,
    ("diffusivity", "D_avg"): 1e-4, ("diffusivity", "D_avg_short"): 1e-4,
    ("diffusivity", "b"): 1e-3, ("diffusivity", "b_short"): 1e-3,
    ("rmsd", "quadratic"): 1e-2, ("rmsd", "quadratic_own"): 1e-2,
}


def rounding_spread(table: str, column: str) -> Optional[float]:
    """Half the step of the study's last printed digit of (table, column); None if unknown."""
    step = PRINTED_STEP.get((table, column))
    return None if step is None else 0.5 * step



#: The study's depth: 10 000 particles in a 20 d x 20 d box, H ~ 24 d (the depth
#: runs/sweeps/study_depth.toml reproduces with 2500 particles in 10 d x 10 d).
STUDY_DEPTH = {"H": 24.0, "n_particles": 10000, "box_x": 20.0, "box_z": 20.0}

#: Runs whose measured depth differs from the study's by more than this fraction carry a depth
#: flag on every comparison: S_D ~ delta-rho/(mu P) depends on the depth through the pressure P.
DEPTH_TOLERANCE = 0.20


def _cases(rhos, fls, thetas, arrangement="mixed"):
    return [(float(r), float(f), float(t), arrangement) for r in rhos for f in fls for t in thetas]


_FIVE = (0.2, 0.4, 0.5, 0.6, 0.8)
_THREE = (0.2, 0.5, 0.8)
_TERNARY = [("3:2:1", c, 25.0, "mixed") for c in ((1 / 3, 1 / 3, 1 / 3), (0.7, 0.2, 0.1),
                                                   (0.1, 0.7, 0.2), (0.2, 0.1, 0.7))]

#: Every table and figure of the study, what it needs and where the report compares with it.
#: A case is (rho_H/rho_L, f_L, theta, start) or, for the ternary mixtures, ("3:2:1", total
#: fractions (f_L, f_M, f_H) in the runner's species order, theta, start).  The cases
#: of the tables follow their published rows above; those of the figures follow the study's
#: captions (figure environments in order: Fig. 1 is the simulation snapshot).
#: ``marks``: (table key, predicate on a row) of the report's marked comparisons that belong to
#: the item; ``drawn``: prefixes of the report's own figures that show what the study's figure
#: shows.
COVERAGE = [
    {"item": "Table 1", "what": "segregation time scales tau_L, tau_H (rho = 3, theta = 25, mixed)",
     "cases": _cases([3], _THREE, [25]), "marks": [("timescale", None)]},
    {"item": "Table 2", "what": "|S_D| against t_f (rho = 3, theta = 25, mixed, pooled over "
                                "five compositions)",
     "cases": _cases([3], _FIVE, [25]), "marks": [("segregation_length", None)]},
    {"item": "Table 3", "what": "pooled quadratic parameters A, B (rho = 1.5 and 3 at 25 deg, "
                                "rho = 3 at 29 deg; five compositions each)",
     "cases": _cases([1.5, 3], _FIVE, [25]) + _cases([3], _FIVE, [29]),
     "marks": [("quadratic", "pooled")]},
    {"item": "Table 4", "what": "heavy-species A_HL, B_HL per composition (rho = 1.5, 25 deg)",
     "cases": _cases([1.5], _FIVE, [25]), "marks": [("quadratic", "single")]},
    {"item": "Table S1", "what": "mean diffusivity D_avg and b (rho = 3, 25 and 29 deg)",
     "cases": _cases([3], _FIVE, [25, 29]), "marks": [("diffusivity", None)]},
    {"item": "Fig. 2", "what": "centre of mass of each species against time with the exponential "
                               "fits (rho = 3, f_L = 0.2, 0.5, 0.8, 25 deg)",
     "cases": _cases([3], _THREE, [25]), "drawn": ["com_"]},
    {"item": "Fig. 3", "what": "shear-rate-scaled segregation velocity against f_j, every "
                               "composition, binned and fitted by a line (rho = 3, 25 deg)",
     "cases": _cases([3], _FIVE, [25]), "drawn": ["vseg_linear_"]},
    {"item": "Fig. 4", "what": "the same in four observation windows 0.5-1, 1.5-2, 2.5-3, 3.5-4 "
                               "tau, each with its line through the origin (rho = 3, 25 deg)",
     "cases": _cases([3], _FIVE, [25]), "drawn": ["vseg_windows_"]},
    {"item": "Fig. 5", "what": "S_D/d against ln rho (25 deg, mixed); its slope C_D is compared "
                               "(derived from Table 2)",
     "cases": _cases([1.5, 2, 3, 5], _THREE, [25]), "marks": [("c_d", None)],
     "drawn": ["sd_vs_rho_"]},
    {"item": "Fig. 6", "what": "segregation and diffusional velocities against f_j in two windows: "
                               "(a, b) identical particles tagged by height, (c, d) rho = 3 mixed, "
                               "(e, f) rho = 3 heavy near the base (f_L = 0.5, 25 deg)",
     "cases": [(1.0, 0.5, 25.0, "tagged"), (3.0, 0.5, 25.0, "mixed"),
               (3.0, 0.5, 25.0, "heavy_near_base")], "drawn": ["vdiff_"]},
    {"item": "Fig. 7", "what": "shear-rate-scaled segregation velocity against f_j with the "
                               "quadratic fits: rho = 1.5 and 3 at 25 deg, rho = 3 at 29 deg",
     "cases": _cases([1.5, 3], _FIVE, [25]) + _cases([3], _FIVE, [29]),
     "drawn": ["vseg_quadratic_"]},
    {"item": "Fig. 8", "what": "initial configurations heavy / light near the base (rho = 3, "
                               "f_L = 0.5, 25 deg)",
     "cases": [(3.0, 0.5, 25.0, "heavy_near_base"), (3.0, 0.5, 25.0, "light_near_base")],
     "drawn": ["initial_"]},
    {"item": "Fig. 9", "what": "steady concentration profiles of DEM against the linear, quadratic "
                               "and particle force-based predictions (rho = 1.5, 2, 3, 5 at "
                               "f_L = 0.2, 0.5, 0.8, 25 deg)",
     "cases": _cases([1.5, 2, 3, 5], _THREE, [25]), "drawn": ["profile_"]},
    {"item": "Fig. 10", "what": "light-species RMSD of the three models against composition "
                                "(rho = 1.5, 2, 3, 5, 25 deg)",
     "cases": _cases([1.5, 2, 3, 5], _THREE, [25]), "marks": [("rmsd", "averaged")],
     "drawn": ["rmsd_"]},
    {"item": "Sec. 5 RMSD", "what": "light-species quadratic RMSD with each composition's own "
                                    "parameters (Fig. 14b: rho = 1.5, f_L = 0.2, 0.5, 0.8; "
                                    "Fig. 10c: rho = 3, f_L = 0.8; 25 deg)",
     "cases": _cases([1.5], _THREE, [25]) + _cases([3], [0.8], [25]),
     "marks": [("rmsd", "own")]},
    {"item": "Fig. 11", "what": "ternary 3:2:1 at equal composition: profiles of the three species "
                                "against the three models (25 deg)", "cases": _TERNARY[:1],
     "drawn": ["profile_"]},
    {"item": "Fig. 12", "what": "ternary 3:2:1 at 70/20/10, 10/70/20, 20/10/70: profiles against "
                                "the three models (25 deg)", "cases": _TERNARY[1:],
     "drawn": ["profile_"]},
    {"item": "Fig. 13", "what": "ternary 3:2:1: RMSD of each species and model at the three "
                                "unequal compositions (25 deg)", "cases": _TERNARY[1:],
     "drawn": ["rmsd_ternary_"]},
    {"item": "Fig. 14", "what": "heavy-species segregation velocity per composition (rho = 1.5, "
                                "25 deg; the data of Table 4)", "cases": _cases([1.5], _FIVE, [25]),
     "drawn": ["vseg_heavy_by_composition_"]},
    {"item": "Fig. S1", "what": "predictions with a constant diffusivity against D = b shear rate "
                                "d^2 (rho = 3; (a) 25 deg, (b) 29 deg)",
     "cases": _cases([3], [0.5], [25, 29]), "drawn": ["constant_diffusivity_"]},
]
