"""Steady-state detection on window averages (numpy only).

Steady means kinetic energy and every species' centre-of-mass height on a plateau: over the last
``n_windows`` windows, the change given by a least-squares line across that span is below
``ke_rtol`` of the mean kinetic energy and below ``com_atol`` (in d) for every species.
"""
from __future__ import annotations

import numpy as np


class SteadyStateDetector:
    def __init__(self, n_windows: int = 5, ke_rtol: float = 0.03, com_atol: float = 0.05):
        self.n_windows, self.ke_rtol, self.com_atol = int(n_windows), ke_rtol, com_atol
        self.accelerating_since: float | None = None
        self.t: list[float] = []
        self.ke: list[float] = []
        self.com: list[list[float]] = []
        self.steady_time: float | None = None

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
            if ok:
                self.steady_time = float(t)
        return self.steady_time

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
                "t": self.t, "ke": self.ke, "com": self.com, "steady_time": self.steady_time,
                "accelerating_since": self.accelerating_since}

    @classmethod
    def from_dict(cls, d: dict) -> "SteadyStateDetector":
        s = cls(d["n_windows"], d["ke_rtol"], d["com_atol"])
        s.t, s.ke, s.com, s.steady_time = list(d["t"]), list(d["ke"]), list(d["com"]), d[
            "steady_time"]
        s.accelerating_since = d.get("accelerating_since")
        return s
