"""The analysis choices that the library functions and the report (``python -m analysis.report``)
share, defined once: a function called without them gives the report's numbers.

* ``DILATION``: the centre-of-mass fits start after the bed's dilation, t0 where the mixture
  centre of mass has done 95 % of its rise (``timescale.fit_dilation``). "sinking-maximum",
  the maximum of the sinking species' centre of mass, starts while the bed still rises in a
  shallow layer and makes the rising species look faster (a fit-window artefact).
* ``STABLE_START`` and ``MAX_SHIFT``: the located t0 is only known to a window, so the fit
  start steps by up to ``MAX_SHIFT`` windows until tau stops moving (``stable_start``).
* ``B``: b in D = b shear_rate d^2 "measured" on the Dataset's own MSD
  (``diffusivity.measured_b``); ``STUDY_B`` is the study's value, for comparison.
* ``DERIVATIVE``: shear rate and df/dy by central differences, at the strip centres where the
  velocities and concentrations are ("forward" is the study's, half a strip off).
"""
DILATION = "mixture-plateau"
STABLE_START = True
MAX_SHIFT = 4
B = "measured"
STUDY_B = 0.041
DERIVATIVE = "central"
