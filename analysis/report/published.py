"""The study's published values, and the lookups that pair a group with them."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Dict, Optional

if TYPE_CHECKING:  # annotations only: discovery imports this module
    from .discovery import Group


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
        "where": ("text of section 5 (the RMSD curves of Figs. 11 and 14 are not tabulated): "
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



CALIBRATION_CASE = ("3", 0.5, 25.0, "mixed")   # (rho, f_L, theta, arrangement) for the drag c



NA = "not available"



STUDY_B = 0.041                     # the study's b in D = b shear_rate d^2



def _pub_timescale(group: Group) -> Dict[str, Optional[float]]:
    P = PUBLISHED["timescale"]
    if not (group.binary and group.ratio_value == P["rho"] and group.theta == P["theta"]
            and group.arrangement == P["arrangement"]):
        return {}
    for row in P["rows"]:
        if abs(row["f_L"] - group.f_light) < 1e-6:
            return {group.light: row["light"], group.heavy: row["heavy"],
                    "mixture": 0.5 * (row["light"] + row["heavy"])}
    return {}



def _pub_sd(fam) -> Dict[float, Dict[str, float]]:
    P = PUBLISHED["segregation_length"]
    if float(fam[0]) == P["rho"] and fam[1] == P["theta"] and fam[2] == P["arrangement"]:
        return {r["t_f"]: r for r in P["rows"]}
    return {}



def _pub_quad(fam, unit) -> Dict[str, float]:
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



def _pub_rmsd(g: Group) -> Optional[float]:
    P = PUBLISHED["rmsd"]
    if not (g.binary and g.theta == P["theta"] and g.arrangement == P["arrangement"]):
        return None
    for r in P["rows"]:
        if r["rho"] == g.ratio_value and abs(r["f_L"] - g.f_light) < 1e-6:
            return r["rmsd"]
    return None
