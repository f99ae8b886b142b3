r"""Reproduction report: the study's tables and figures regenerated from whatever runs exist.

    python -m analysis.report RESULTS_DIR --out REPORT_DIR [--bin-width 0.02] [--b measured]
        [--derivative central] [--min-particles 2] [--dilation mixture-plateau] [--in-sample]

walks RESULTS_DIR recursively for run directories (a ``profiles.nc``, normally with the runner's
``config.toml`` and ``status.json``; sweep roots add ``index.json``), groups the runs by
(density ratio, composition, inclination, initial arrangement) and writes

* ``REPORT_DIR/report.md``: a header (the flowing-layer depth measured on the Datasets against
  the study's H ~ 24 d, box, particle count, each contact set with the error that
  ``benchmarks/results/segregation_error.json`` measured for it, runs found, wall times), a
  coverage section (every table and figure of the study: what it needs, its status) and every
  table, each beside the study's published values where the study has them, each such
  comparison marked ``reproduced`` / ``differs by X % (spread Y %)`` / ``not run`` (rule:
  ``marks.MARK_RULE``), with links to the figures;
* ``REPORT_DIR/tables.json``: the same tables as data (value and standard error separately),
  with the header (``header``), the marks and the coverage (``coverage``);
* ``REPORT_DIR/figures/*.png``.

Tables: segregation time scales (tau per species and mixture, t0); S_D against the observation
time t_f = tau, 1.5 tau, 2 tau, 2.5 tau; C_D; quadratic parameters (A_LH, B_LH, A_HL, B_HL);
mean diffusivity (and b); the rheology mu(I), phi(I) of the particle force-based model, fitted
to the monodisperse runs found (>= 3 angles; else the placeholder, said so); RMSD of the linear,
quadratic and particle force-based predictions against the DEM steady profile.  Figures: each
table's, and the study's Figs 4 (S_D in four observation windows), 6 (diffusional velocity),
8 (initial arrangements), 13 (ternary RMSD), 14 (heavy species per composition) and S1
(constant diffusivity).  A table whose inputs are missing still appears, with a
"not available: reason" row; runs that did not reach steady state contribute their last windows
and are flagged.  The steady windows start at the latest of: the plateau on which the runner
called the flow steady, t0 + 3 tau, and the first window from which no centre of mass drifts by
more than STEADY_DRIFT_ATOL (0.05 d, a least-squares line) to the end of the record (a slow
tail, as of a bed inverted at the start, passes a 5-window plateau); a record that drifts over
every later span of 5 windows is flagged not steady.  A fitted tau whose standard error exceeds
TAU_REL_STDERR_FLAG (20 %) of it is flagged poorly constrained (a start already near its end
state).  Every start is predicted with the mixed start's empirical parameters (the study's
choice); an N-species mixture with the binaries' C_D and each pair's quadratic A_ij, B_ij from
the binary family of that pair's density ratio.

Analysis choices (each a command-line option, each stated in the report): b in D = b shear_rate d^2
is measured on each run from its MSD by default (``--b 0.041`` for the study's value); shear rate
and df/dy are central differences at the strip centres (``--derivative forward``: the study's);
the diffusional correction leaves out strips with fewer than 2 particles of the species
(``--min-particles``); the centre-of-mass fits start when the bed's dilation is 95 % done
(``--dilation sinking-maximum``: at the maximum of the sinking species); the empirical laws
predict each composition from fits that leave that composition out (``--in-sample``: fitted on
all), and every prediction is labelled in-sample or out-of-sample.  Observation windows are in
units of each group's own tau, except for the heavy- and light-near-base starts and the tagged
identical particles: their windows (and steady state) count in the tau of the well-mixed case
of the same mixture (rho = 3 for the tagged control), as the study sets them beside it; their
own centre-of-mass fits stay in Table 1.

Modules, each importing only those above it: ``published`` (the study's values),
``discovery`` (run directories and groups), ``analyses`` (the options, time scales, steady
windows, diffusivity, rheology), ``segregation_fits`` (S_D, C_D, quadratic coefficients),
``predictions`` (the continuum models and their RMSD), ``tables``, ``contacts`` (comparing and
describing contact sets), ``marks`` (depth, contact sets and their error bound, the marking
rule, coverage), ``figures``, ``header`` (the runs, depth and contact sets of the header),
``spreads`` (the seed-to-seed spreads of the marks), ``definitions`` (the study's definitions
beside ours), ``rendering`` (:func:`build_report`: tables.json and report.md), ``cli`` (the
command line), ``effects`` (``python -m analysis.report.effects``: what each analysis choice
changes).

Nothing here imports Taichi: the report needs only the Datasets (docs/dataset.md) and the
analysis package.  Replicate runs of one group (e.g. different seeds) are averaged window by
window before the analysis (an ensemble mean, which is what the study's single runs estimate);
each replicate is also analysed on its own, and the spread of those analyses is the spread the
comparisons with the published values are judged against.
"""
from .published import (  # noqa: F401
    CALIBRATION_CASE, NA, PUBLISHED, QUADRATIC_WINDOW, STEADY_AFTER_TAU, STEADY_DRIFT_ATOL,
    STUDY_B, T_F, TAU_REL_STDERR_FLAG,
)
from .discovery import Group, Run, find_run_dirs, group_runs, load_run  # noqa: F401
from .analyses import Options  # noqa: F401
from .tables import Table  # noqa: F401
from .rendering import ReportError, build_report  # noqa: F401
from .cli import build_parser, main  # noqa: F401

__all__ = ["CALIBRATION_CASE", "NA", "PUBLISHED", "QUADRATIC_WINDOW", "STEADY_AFTER_TAU",
           "STEADY_DRIFT_ATOL", "STUDY_B", "TAU_REL_STDERR_FLAG",
           "T_F", "Group", "Run", "find_run_dirs", "group_runs", "load_run", "Options", "Table",
           "ReportError", "build_parser", "build_report", "main"]
