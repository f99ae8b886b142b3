"""Steady-state detection on window averages (numpy and scipy only).

Steady means kinetic energy and every species' centre-of-mass height on a plateau: over the last
``n_windows`` windows, the change given by a least-squares line across that span is below
``ke_rtol`` of the mean kinetic energy and below ``com_atol`` (in d) for every species.

A plateau over a few windows is not enough while the species still separate slowly: at the
study's depth the 29 degree run (segregation time tau ~ 610) met it at 2.2 tau, with 11 % of the
separation still to come. So the detector also fits the separation of the first and last species'
centres of mass, s(t) = s_inf + (s_0 - s_inf) exp(-t/tau), to the whole record and asks for
``relaxation_times`` tau of flow before it calls the flow steady; 4 is the study's observation
span. With more than two species it fits each middle species' centre of mass less the
mixture's (number-weighted by ``fractions``, the config's) too and takes the slowest tau: the
middle species can settle much more slowly than the outer two separate (3:2:1 at 70/20/10: the
light-heavy separation gave tau = 759 and stopped the run at 3098, where the analysis fits
tau = 1599 to the medium species on that record, 1159 on the record to 4200). The mixture's
centre, not the plain mean of the species' centres: both take out the dilation every species
shares, but at 70/20/10 the medium species' offset from the plain mean carries the light and
heavy species' slow start, and fitted from the tilt it gave tau = 2614 on the record to 4200
(1313 from the mixture's centre), a stop twice as late as needed. Fitted from the tilt, the slow start of the separation while the bed dilates makes this tau
longer than the analysis's (fitted after the dilation): 798 against 606 for that 29 degree run,
so 4 of them reach 4.3 of the analysis's after its dilation time (550). A mixture that does not
separate (or one species) is judged on the plateau alone.
"""
from __future__ import annotations

import numpy as np


class SteadyStateDetector:
    def __init__(self, n_windows: int = 5, ke_rtol: float = 0.03, com_atol: float = 0.05,
                 relaxation_times: float = 4.0, fractions=None):
        self.n_windows, self.ke_rtol, self.com_atol = int(n_windows), ke_rtol, com_atol
        self.relaxation_times = float(relaxation_times)
        # number fractions of the species (None: equal weights, the plain mean)
        self.fractions = None if fractions is None else [float(f) for f in np.ravel(fractions)]
        if self.fractions is not None and (any(f < 0 for f in self.fractions)
                                           or not sum(self.fractions) > 0):
            raise ValueError(f"fractions must be >= 0 with a positive sum, got {fractions!r}")
        self.accelerating_since: float | None = None
        self.t: list[float] = []
        self.ke: list[float] = []
        self.com: list[list[float]] = []
        self.steady_time: float | None = None
        self.relaxation_time: float | None = None  # the last fitted tau of the separation

    @staticmethod
    def _change(t, y):
        t = np.asarray(t, float)
        y = np.asarray(y, float)
        slope = np.polyfit(t - t.mean(), y, 1)[0]
        return abs(slope * (t[-1] - t[0]))

    def update(self, t: float, ke: float, com) -> float | None:
        """Add a window; return the time steady state was first detected (or None)."""
        self.t.append(float(t))
        self.ke.append(float(ke))
        self.com.append([] if com is None else [float(c) for c in np.ravel(com)])
        self._check_acceleration()
        if self.steady_time is None and len(self.t) >= self.n_windows:
            t_ = self.t[-self.n_windows:]
            ok = self._change(t_, self.ke[-self.n_windows:]) <= self.ke_rtol * abs(
                np.mean(self.ke[-self.n_windows:]))
            com_ = np.array(self.com[-self.n_windows:])
            if com_.size:
                ok = ok and all(self._change(t_, com_[:, s]) <= self.com_atol
                                for s in range(com_.shape[1]))
            if ok and self._relaxed():
                self.steady_time = float(t)
        return self.steady_time

    def _separations(self):
        """(t, [s, ...]) over the whole record: the separation of the first and last species'
        centres of mass, then, for each species between them, its centre of mass less the
        mixture's (which takes out the dilation every species shares); None with fewer than two
        species or four windows. A binary has the separation only."""
        com = np.array(self.com, float)
        if com.ndim != 2 or com.shape[1] < 2 or len(com) < 4:
            return None
        if self.fractions is not None and len(self.fractions) != com.shape[1]:
            raise ValueError(f"{len(self.fractions)} fractions for {com.shape[1]} species")
        w = np.ones(com.shape[1]) if self.fractions is None else np.asarray(self.fractions)
        mean = com @ (w / w.sum())
        middle = [com[:, i] - mean for i in range(1, com.shape[1] - 1)]
        return np.asarray(self.t, float), [com[:, 0] - com[:, -1]] + middle

    @staticmethod
    def _fit_tau(t, s) -> float | None:
        """tau of s(t) = s_inf + (s_0 - s_inf) exp(-(t - t_0)/tau); None where none fits."""
        from scipy.optimize import curve_fit

        span = t[-1] - t[0]

        def model(x, s_inf, amp, tau):
            return s_inf + amp * np.exp(-(x - t[0]) / tau)

        p0 = (s[-1], s[0] - s[-1], max(span / 3.0, 1e-9))
        try:
            (_, _, tau), _ = curve_fit(model, t, s, p0=p0,
                                       bounds=([-np.inf, -np.inf, 1e-3 * span],
                                               [np.inf, np.inf, 1e3 * span]), maxfev=2000)
        except (RuntimeError, ValueError):
            return None
        return float(tau)

    def _separation_tau(self):
        """``(judged, tau)`` of the separations on the record so far: judged False where the
        plateau alone decides (the rule is off, one species, too few windows, or nothing
        separates beyond the plateau tolerance); else the slowest tau of those that move, None
        where no exponential fits one of them."""
        sep = self._separations()
        if self.relaxation_times <= 0 or sep is None:
            return False, None
        t, seps = sep
        # a series that neither separates nor mixes beyond the plateau tolerance sets no time
        moving = [s for s in seps if abs(s[-1] - s[0]) >= self.com_atol]
        if not moving:
            return False, None
        taus = [self._fit_tau(t, s) for s in moving]
        if any(tau is None for tau in taus):
            return True, None
        return True, max(taus)

    def _relaxed(self) -> bool:
        """Has the flow run ``relaxation_times`` fitted separation times?"""
        judged, tau = self._separation_tau()
        if not judged:
            return True
        if tau is None:
            return False  # no exponential fits yet: keep running (the duration caps the run)
        self.relaxation_time = tau
        return self.t[-1] >= self.relaxation_times * tau

    def projection(self) -> dict:
        """Where the run is headed, on the record so far, for progress reports (changes nothing):
        ``relaxation_time``, the separation's tau fitted now, and ``steady_not_before``, the
        earliest flow time the relaxation rule allows on that fit (``relaxation_times`` tau; the
        plateau must hold there too, so steady state comes then or later). Once steady, the
        steady time. None where the rule cannot tell: one species, a mixture that does not
        separate (judged on the plateau alone), or no exponential fitting yet.
        ``projection_constrained`` says whether the record pins that tau (``constrained``: it
        reaches one tau); an unconstrained ``steady_not_before`` is a guess from curvature."""
        if self.steady_time is not None:
            return {"relaxation_time": self.relaxation_time,
                    "steady_not_before": self.steady_time, "projection_constrained": True}
        _, tau = self._separation_tau()
        return {"relaxation_time": tau,
                "steady_not_before": None if tau is None else self.relaxation_times * tau,
                "projection_constrained": self.constrained(tau, self.t[-1] if self.t else 0.0)}

    @staticmethod
    def constrained(tau: float | None, now: float) -> bool:
        """Whether a fitted separation tau is pinned by a record reaching ``now``: a record
        shorter than one tau is close to a straight line, whose curvature alone sets tau (at
        0.03 tau a run that ends at 4 tau can fit a tau 100 times too long), or still holds the
        bed's dilation after the tilt, which no exponential from the tilt follows (a rho = 1.5
        run fitted tau = 790 at t = 500, 0.63 of it, for a tau near 2000)."""
        return tau is not None and now >= tau

    def _check_acceleration(self):
        """Flag an accelerating (unsteady) flow: kinetic energy rising window after window by
        more than the plateau tolerance each time, over the last three windows."""
        if len(self.ke) < 3:
            return
        k = np.asarray(self.ke[-3:])
        if np.all(np.diff(k) > self.ke_rtol * np.abs(k[:-1])) and k[-1] > 0:
            if self.accelerating_since is None:
                self.accelerating_since = self.t[-3]
        else:
            self.accelerating_since = None

    @property
    def regime(self) -> str:
        if self.accelerating_since is not None:
            return "accelerating"
        if self.steady_time is not None:
            return "steady"
        return "undetermined"

    def to_dict(self) -> dict:
        return {"n_windows": self.n_windows, "ke_rtol": self.ke_rtol, "com_atol": self.com_atol,
                "relaxation_times": self.relaxation_times, "fractions": self.fractions,
                "t": self.t, "ke": self.ke,
                "com": self.com, "steady_time": self.steady_time,
                "accelerating_since": self.accelerating_since,
                "relaxation_time": self.relaxation_time}

    @classmethod
    def from_dict(cls, d: dict, fractions=None) -> "SteadyStateDetector":
        """The detector of a checkpoint. The record is replayed through this version's rule, so
        a run stopped by an older, laxer rule (a checkpoint without ``relaxation_times``)
        continues when resumed instead of stopping again at once; one without ``fractions``
        (written before the middle species were judged against the mixture's centre) takes
        ``fractions`` if given."""
        s = cls(d["n_windows"], d["ke_rtol"], d["com_atol"],
                d.get("relaxation_times", cls().relaxation_times),
                d.get("fractions") if d.get("fractions") is not None else fractions)
        for t, ke, com in zip(d["t"], d["ke"], d["com"]):
            s.update(t, ke, com if len(com) else None)
        return s


def project(t, com, relaxation_times: float = 4.0, com_atol: float = 0.05,
            fractions=None) -> dict:
    """``SteadyStateDetector.projection`` of a record given as window end times and centres of
    mass (time, species): e.g. read back from a Dataset whose runner wrote no projection."""
    det = SteadyStateDetector(relaxation_times=relaxation_times, com_atol=com_atol,
                              fractions=fractions)
    det.t = [float(x) for x in np.ravel(t)]
    det.com = [[float(c) for c in row] for row in np.atleast_2d(np.asarray(com, float))]
    return det.projection()
