"""The runner's strip reduction on numpy arrays: one sample per frame, averaged over windows.

Mirrors ``taichi_chute.reduce.StripReducer`` quantity by quantity (docs/dataset.md): the
partial volumes are the same definition (``taichi_chute.strips.slab_volume``), every sample adds
numerators and denominators to per-strip sums, and a window's value is the ratio of the sums. Only
the order of the floating-point additions differs (bincount here, index blocks there), so the two
agree to round-off on the same particle states. The stress is not here: it needs the contact
forces, which a particle dump does not hold.
"""
from __future__ import annotations

import math
from typing import Dict, Sequence

import numpy as np

from taichi_chute.strips import slab_volume, strip_of


class StripAccumulator:
    def __init__(self, n_strips: int, width: float, radius: Sequence[float],
                 mass: Sequence[float], fields, lag_samples=(), n_particles: int = 0,
                 rotational: bool = True):
        self.K = int(n_strips)
        self.width = float(width)
        self.radius = np.asarray(radius, np.float64)
        self.mass = np.asarray(mass, np.float64)
        # the engine's solid-sphere inertia (taichi_chute/engine.py)
        self.inertia = 0.4 * self.mass * self.radius ** 2
        self.S = len(self.radius)
        self.fields = set(fields)
        self.rotational = bool(rotational)
        self.lag_samples = [int(k) for k in lag_samples]
        self.want_msd = "msd" in self.fields and len(self.lag_samples) > 0
        # strips a sphere can overlap: its diameter's worth plus the partial ones at both ends
        self.span = int(math.ceil(2.0 * self.radius.max() / self.width)) + 2
        if self.want_msd:
            self.n_origins = max(self.lag_samples) + 1
            self.o_y = np.zeros((self.n_origins, n_particles))
            self.o_strip = np.zeros((self.n_origins, n_particles), np.int64)
            self.origin_valid = np.zeros(self.n_origins, bool)
            self.sample_index = 0
        self.reset()

    def reset(self):
        K, S = self.K, self.S
        self.a_vol = np.zeros((K, S))
        self.a_mom = np.zeros((K, S, 3))
        self.a_count = np.zeros((K, S))
        self.a_temp = np.zeros(K)
        self.a_com = np.zeros(S)
        self.a_ke_t = np.zeros(S)
        self.a_ke_r = np.zeros(S)
        if self.want_msd:
            L = len(self.lag_samples)
            self.a_msd = np.zeros((L, K, S))
            self.a_msd_n = np.zeros((L, K, S))
        self.n_samples = 0

    def sample(self, y, v, w, s):
        """Add one particle state: heights ``y`` (n,), velocities ``v`` and spins ``w`` (n, 3; w
        may be None), species indices ``s`` (n,), in d, sqrt(g d), sqrt(g/d)."""
        K, S, wd = self.K, self.S, self.width
        y = np.asarray(y, np.float64)
        s = np.asarray(s, np.int64)
        R = self.radius[s]
        k0 = np.maximum(strip_of(y - R, wd, K), 0)
        k1 = np.minimum(strip_of(y + R, wd, K), K - 1)
        idx, kk, vv = [], [], []
        for j in range(self.span):
            k = k0 + j
            m = k <= k1
            if not m.any():
                continue
            i = np.nonzero(m)[0]
            y1 = k[i] * wd
            V = slab_volume(y[i], R[i], y1, y1 + wd)
            pos = V > 0.0
            idx.append(i[pos])
            kk.append(k[i][pos])
            vv.append(V[pos])
        idx = np.concatenate(idx) if idx else np.zeros(0, np.int64)
        kk = np.concatenate(kk) if kk else np.zeros(0, np.int64)
        V = np.concatenate(vv) if vv else np.zeros(0)
        cell = kk * S + s[idx]
        vol = np.bincount(cell, weights=V, minlength=K * S).reshape(K, S)
        mom = np.stack([np.bincount(cell, weights=V * v[idx, c], minlength=K * S)
                        for c in range(3)], -1).reshape(K, S, 3)
        self.a_vol += vol
        self.a_mom += mom
        kc = strip_of(y, wd, K)
        inside = (kc >= 0) & (kc < K)
        self.a_count += np.bincount(kc[inside] * S + s[inside],
                                    minlength=K * S).reshape(K, S)
        nsum = np.bincount(s, minlength=S).astype(np.float64)
        ysum = np.bincount(s, weights=y, minlength=S)
        has = nsum > 0
        self.a_com[has] += ysum[has] / nsum[has]
        self.a_ke_t += np.bincount(s, weights=0.5 * self.mass[s] * np.einsum("ij,ij->i", v, v),
                                   minlength=S)
        if self.rotational:
            self.a_ke_r += np.bincount(
                s, weights=0.5 * self.inertia[s] * np.einsum("ij,ij->i", w, w), minlength=S)
        if "granular_temperature" in self.fields:
            vt = vol.sum(1)
            mt = mom.sum(1)
            vmix = np.zeros((K, 3))
            np.divide(mt, vt[:, None], out=vmix, where=vt[:, None] > 0.0)
            dv = v[idx] - vmix[kk]
            self.a_temp += np.bincount(kk, weights=V * np.einsum("ij,ij->i", dv, dv),
                                       minlength=K)
        if self.want_msd:
            # the runner's ring of origins: a lag of L samples pairs this state with the origin
            # stored L samples ago; the strip of origin is unclamped (outside: not counted)
            t = self.sample_index
            o = t % self.n_origins
            self.o_y[o] = y
            self.o_strip[o] = np.floor(y / wd).astype(np.int64)
            self.origin_valid[o] = True
            for li, L in enumerate(self.lag_samples):
                if t - L >= 0 and self.origin_valid[(t - L) % self.n_origins]:
                    q = (t - L) % self.n_origins
                    k = self.o_strip[q]
                    ok = (k >= 0) & (k < K)
                    dy = y[ok] - self.o_y[q][ok]
                    c = k[ok] * S + s[ok]
                    self.a_msd[li] += np.bincount(c, weights=dy * dy,
                                                  minlength=K * S).reshape(K, S)
                    self.a_msd_n[li] += np.bincount(c, minlength=K * S).reshape(K, S)
            self.sample_index += 1
        self.n_samples += 1

    def window(self, area: float) -> Dict[str, np.ndarray]:
        """Window averages in the Dataset's variable names (as StripReducer.window)."""
        m = max(self.n_samples, 1)
        vstrip = area * self.width
        vol, mom = self.a_vol, self.a_mom
        f = self.fields
        out = {}
        if "packing_fraction" in f:
            out["packing_fraction"] = vol / (m * vstrip)
        if "particle_count" in f:
            out["particle_count"] = self.a_count / m
        if "velocity" in f:
            with np.errstate(invalid="ignore", divide="ignore"):
                vs = np.where(vol[..., None] > 0, mom / vol[..., None], np.nan)
                vt = vol.sum(1)
                vm = np.where(vt[:, None] > 0, mom.sum(1) / vt[:, None], np.nan)
            for c, ax in enumerate("xyz"):
                out[f"velocity_{ax}"] = vs[..., c]
                out[f"mixture_velocity_{ax}"] = vm[:, c]
        if "granular_temperature" in f:
            vt = vol.sum(1)
            with np.errstate(invalid="ignore", divide="ignore"):
                out["granular_temperature"] = np.where(vt > 0, self.a_temp / (3.0 * vt), np.nan)
        if "center_of_mass" in f:
            out["center_of_mass_y"] = self.a_com / m
        if "kinetic_energy" in f:
            out["kinetic_energy_translational"] = self.a_ke_t / m
            if self.rotational:
                out["kinetic_energy_rotational"] = self.a_ke_r / m
        if self.want_msd:
            with np.errstate(invalid="ignore", divide="ignore"):
                out["msd_y"] = np.where(self.a_msd_n > 0, self.a_msd / self.a_msd_n, np.nan)
        return out


__all__ = ["StripAccumulator"]
