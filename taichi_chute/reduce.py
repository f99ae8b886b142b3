"""On-the-fly reductions to strips (Taichi kernels), accumulated over averaging windows.

Like LAMMPS ``fix ave/chunk`` with ``norm all``: every sample adds numerators and denominators to
per-strip accumulators; a window's value is the ratio of the sums. Each strip is owned by one
thread that visits the particles serially, so sums are deterministic (no float atomics) and a
resumed run reproduces an uninterrupted one bit for bit.

Partial volumes: a sphere of radius R centred at y_c and a strip [y1, y2], with
a = max(y1 - y_c, -R), b = min(y2 - y_c, R): V = pi (R^2 (b - a) - (b^3 - a^3)/3) if b > a.

Stress (compressive positive): sigma = (1/V_strip) [sum_i f_ik m_i dv dv + sum_c g_ck F_ij r_ij],
with f_ik the fraction of particle i's volume in strip k, dv = v_i - v_mix(strip), F_ij the force on
i from j, r_ij = x_i - x_j and g_ck the fraction of the branch vector's y-extent inside the strip.
"""
import math

import numpy as np

from ._ti import np_real, ti

PI = math.pi


@ti.data_oriented
class StripReducer:
    def __init__(self, engine, n_strips: int, strip_width: float, fields, msd_lag_samples=()):
        self.e = engine
        self.n_strips = int(n_strips)
        self.width = float(strip_width)
        self.S = engine.n_species
        self.fields = set(fields)
        self.want_velocity = bool(self.fields & {"velocity", "granular_temperature", "stress"})
        self.want_temperature = "granular_temperature" in self.fields
        self.want_stress = "stress" in self.fields
        self.want_msd = "msd" in self.fields and len(msd_lag_samples) > 0
        self.lag_samples = [int(k) for k in msd_lag_samples]
        K, S, n = self.n_strips, self.S, engine.n
        R = engine.x.dtype if hasattr(engine.x, "dtype") else ti.f64
        fb = ti.FieldsBuilder()
        # per-sample values
        self.s_vol = ti.field(R)
        self.s_mom = ti.Vector.field(3, R)
        fb.dense(ti.ij, (K, S)).place(self.s_vol, self.s_mom)
        # window accumulators
        self.a_vol = ti.field(R)
        self.a_mom = ti.Vector.field(3, R)
        self.a_count = ti.field(R)
        fb.dense(ti.ij, (K, S)).place(self.a_vol, self.a_mom, self.a_count)
        self.a_temp = ti.field(R)
        self.a_stress = ti.Matrix.field(3, 3, R)
        fb.dense(ti.i, K).place(self.a_temp, self.a_stress)
        self.a_com = ti.field(R)
        self.a_ke_t = ti.field(R)
        self.a_ke_r = ti.field(R)
        fb.dense(ti.i, S).place(self.a_com, self.a_ke_t, self.a_ke_r)
        self.n_samples = 0
        if self.want_msd:
            L = len(self.lag_samples)
            self.n_origins = max(self.lag_samples) + 1
            self.o_y = ti.field(R)
            self.o_strip = ti.field(ti.i32)
            fb.dense(ti.ij, (self.n_origins, max(n, 1))).place(self.o_y, self.o_strip)
            self.a_msd = ti.field(R)
            self.a_msd_n = ti.field(R)
            fb.dense(ti.ijk, (L, K, S)).place(self.a_msd, self.a_msd_n)
            self.origin_valid = np.zeros(self.n_origins, bool)
            self.sample_index = 0
        self._tree = fb.finalize()
        self.reset()

    # ------------------------------------------------------------ kernels
    @ti.func
    def slab_volume(self, yc, R, y1, y2):
        a = ti.max(y1 - yc, -R)
        b = ti.min(y2 - yc, R)
        v = 0.0
        if b > a:
            v = PI * (R * R * (b - a) - (b * b * b - a * a * a) / 3.0)
        return v

    @ti.kernel
    def _clear(self):
        for k, s in self.a_vol:
            self.a_vol[k, s] = 0.0
            self.a_mom[k, s] = ti.Vector([0.0, 0.0, 0.0])
            self.a_count[k, s] = 0.0
        for k in self.a_temp:
            self.a_temp[k] = 0.0
            self.a_stress[k] = ti.Matrix.zero(self.a_stress.dtype, 3, 3)
        for s in self.a_com:
            self.a_com[s] = 0.0
            self.a_ke_t[s] = 0.0
            self.a_ke_r[s] = 0.0

    @ti.kernel
    def _sample_volumes(self):
        for k in range(self.n_strips):
            y1 = k * self.width
            y2 = y1 + self.width
            for s in range(self.S):
                self.s_vol[k, s] = 0.0
                self.s_mom[k, s] = ti.Vector([0.0, 0.0, 0.0])
            for i in range(self.e.n):
                s = self.e.species[i]
                yc = self.e.x[i][1]
                V = self.slab_volume(yc, self.e.radius[s], y1, y2)
                if V > 0.0:
                    self.s_vol[k, s] += V
                    self.s_mom[k, s] += V * self.e.v[i]
                if y1 <= yc < y2:
                    self.a_count[k, s] += 1.0
            for s in range(self.S):
                self.a_vol[k, s] += self.s_vol[k, s]
                self.a_mom[k, s] += self.s_mom[k, s]

    @ti.func
    def mixture_velocity(self, k):
        vol = 0.0
        mom = ti.Vector([0.0, 0.0, 0.0])
        for s in range(self.S):
            vol += self.s_vol[k, s]
            mom += self.s_mom[k, s]
        out = ti.Vector([0.0, 0.0, 0.0])
        if vol > 0.0:
            out = mom / vol
        return out

    @ti.kernel
    def _sample_fluctuations(self, nbr: ti.template(), count: ti.template(),
                             xi: ti.template()):
        k_n = self.e.params[0]
        k_t = self.e.params[1]
        gamma_t = self.e.params[2]
        mu = self.e.params[3]
        reach = 2.0 * self.e.cut
        for k in range(self.n_strips):
            y1 = k * self.width
            y2 = y1 + self.width
            vmix = self.mixture_velocity(k)
            temp = 0.0
            sig = ti.Matrix.zero(self.a_stress.dtype, 3, 3)
            for i in range(self.e.n):
                s = self.e.species[i]
                Ri = self.e.radius[s]
                yc = self.e.x[i][1]
                V = self.slab_volume(yc, Ri, y1, y2)
                if V > 0.0:
                    dv = self.e.v[i] - vmix
                    temp += V * dv.dot(dv)
                    if ti.static(self.want_stress):
                        frac = V / (4.0 / 3.0 * PI * Ri * Ri * Ri)
                        sig += frac * self.e.mass[s] * dv.outer_product(dv)
                if ti.static(self.want_stress):
                    if y1 - reach < yc < y2 + reach:
                        # each pair once: the leading half of the row (j > i) holds the
                        # pair's spring history
                        for c in range(self.e.nl.half[i]):
                            j = nbr[i, c]
                            if True:
                                xj = ti.Vector([0.0, 0.0, 0.0])
                                vj = ti.Vector([0.0, 0.0, 0.0])
                                wj = ti.Vector([0.0, 0.0, 0.0])
                                Rj = self.e.base_radius * 1.0
                                m_eff = self.e.mass[s]
                                gamma_n = self.e.gamma_nb[s]
                                if j < self.e.n:
                                    sj = self.e.species[j]
                                    xj = self.e.x[j]
                                    vj = self.e.v[j]
                                    wj = self.e.w[j]
                                    Rj = self.e.radius[sj]
                                    m_eff = self.e.m_eff[s, sj]
                                    gamma_n = self.e.gamma_n[s, sj]
                                else:
                                    xj = self.e.xb[j - self.e.n]
                                d = self.e.min_image(self.e.x[i] - xj)
                                r2 = d.dot(d)
                                rsum = Ri + Rj
                                if r2 < rsum * rsum:
                                    r = ti.sqrt(r2)
                                    nrm = d / r
                                    vrel = self.e.v[i] - vj
                                    vn = vrel.dot(nrm)
                                    fn = k_n * (rsum - r) - m_eff * gamma_n * vn
                                    f = fn * nrm
                                    if ti.static(self.e.friction):
                                        vt = vrel - vn * nrm - (Ri * self.e.w[i] + Rj * wj).cross(nrm)
                                        ft = -k_t * xi[i, c] - m_eff * gamma_t * vt
                                        cap = mu * ti.abs(fn)
                                        ftl = ft.norm()
                                        if ftl > cap:
                                            ft *= cap / ftl
                                        f += ft
                                    lo = ti.min(yc, yc - d[1])
                                    hi = ti.max(yc, yc - d[1])
                                    g = 0.0
                                    if hi - lo > 1e-12:
                                        g = ti.max(0.0, ti.min(hi, y2) - ti.max(lo, y1)) / (hi - lo)
                                    elif y1 <= lo < y2:
                                        g = 1.0
                                    sig += g * f.outer_product(d)
            self.a_temp[k] += temp
            if ti.static(self.want_stress):
                self.a_stress[k] += sig

    @ti.kernel
    def _sample_species(self):
        for s in range(self.S):
            ysum = 0.0
            nsum = 0.0
            ket = 0.0
            ker = 0.0
            for i in range(self.e.n):
                if self.e.species[i] == s:
                    ysum += self.e.x[i][1]
                    nsum += 1.0
                    ket += 0.5 * self.e.mass[s] * self.e.v[i].dot(self.e.v[i])
                    ker += 0.5 / self.e.inv_inertia[s] * self.e.w[i].dot(self.e.w[i])
            if nsum > 0:
                self.a_com[s] += ysum / nsum
            self.a_ke_t[s] += ket
            self.a_ke_r[s] += ker

    @ti.kernel
    def _store_origin(self, o: ti.i32):
        for i in range(self.e.n):
            yc = self.e.x[i][1]
            self.o_y[o, i] = yc
            self.o_strip[o, i] = int(ti.floor(yc / self.width))

    @ti.kernel
    def _accumulate_msd(self, li: ti.i32, o: ti.i32):
        for k in range(self.n_strips):
            for i in range(self.e.n):
                if self.o_strip[o, i] == k:
                    s = self.e.species[i]
                    dy = self.e.x[i][1] - self.o_y[o, i]
                    self.a_msd[li, k, s] += dy * dy
                    self.a_msd_n[li, k, s] += 1.0

    @ti.kernel
    def _clear_msd(self):
        for li, k, s in self.a_msd:
            self.a_msd[li, k, s] = 0.0
            self.a_msd_n[li, k, s] = 0.0

    # ------------------------------------------------------------ host side
    def reset(self):
        """Start a new averaging window."""
        self._clear()
        if self.want_msd:
            self._clear_msd()
        self.n_samples = 0

    def sample(self):
        """Add one sample of the engine's current state to the window."""
        e = self.e
        self._sample_volumes()
        if self.want_temperature or self.want_stress:
            xi = e.nl.xi if e.friction else e.nl.nbr
            self._sample_fluctuations(e.nl.nbr, e.nl.count, xi)
        self._sample_species()
        if self.want_msd:
            # origin slots form a ring indexed by sample number; a lag of L samples pairs the
            # current state with the origin stored L samples ago
            t = self.sample_index
            self._store_origin(t % self.n_origins)
            self.origin_valid[t % self.n_origins] = True
            for li, L in enumerate(self.lag_samples):
                if t - L >= 0 and self.origin_valid[(t - L) % self.n_origins]:
                    self._accumulate_msd(li, (t - L) % self.n_origins)
            self.sample_index += 1
        self.n_samples += 1

    def window(self, area: float) -> dict:
        """Window averages as numpy arrays, in the Dataset's variable names."""
        m = max(self.n_samples, 1)
        vstrip = area * self.width
        vol = self.a_vol.to_numpy().astype(np.float64)
        mom = self.a_mom.to_numpy().astype(np.float64)
        out = {}
        f = self.fields
        if "packing_fraction" in f:
            out["packing_fraction"] = vol / (m * vstrip)
        if "particle_count" in f:
            out["particle_count"] = self.a_count.to_numpy().astype(np.float64) / m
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
                out["granular_temperature"] = np.where(
                    vt > 0, self.a_temp.to_numpy() / (3.0 * vt), np.nan)
        if "stress" in f:
            sig = self.a_stress.to_numpy().astype(np.float64) / (m * vstrip)
            for a, b in ("xx", "yy", "zz", "xy", "xz", "yz"):
                out[f"stress_{a}{b}"] = sig[:, "xyz".index(a), "xyz".index(b)]
        if "center_of_mass" in f:
            out["center_of_mass_y"] = self.a_com.to_numpy().astype(np.float64) / m
        if "kinetic_energy" in f:
            out["kinetic_energy_translational"] = self.a_ke_t.to_numpy().astype(np.float64) / m
            out["kinetic_energy_rotational"] = self.a_ke_r.to_numpy().astype(np.float64) / m
        if self.want_msd:
            num = self.a_msd.to_numpy().astype(np.float64)
            den = self.a_msd_n.to_numpy().astype(np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                out["msd_y"] = np.where(den > 0, num / den, np.nan)
        return out

    # ---------------------------------------------------------- checkpoints
    _ACC = ("a_vol", "a_mom", "a_count", "a_temp", "a_stress", "a_com", "a_ke_t", "a_ke_r")
    _MSD = ("o_y", "o_strip", "a_msd", "a_msd_n")

    def export(self) -> tuple[dict, dict]:
        names = self._ACC + (self._MSD if self.want_msd else ())
        arrays = {"reducer_" + k: getattr(self, k).to_numpy() for k in names}
        meta = {"n_samples": self.n_samples}
        if self.want_msd:
            arrays["reducer_origin_valid"] = self.origin_valid.copy()
            meta["sample_index"] = self.sample_index
        return arrays, meta

    def load(self, arrays: dict, meta: dict):
        names = self._ACC + (self._MSD if self.want_msd else ())
        for k in names:
            fld = getattr(self, k)
            a = arrays["reducer_" + k]
            fld.from_numpy(a.astype(np.int32) if k == "o_strip" else a.astype(np_real()))
        self.n_samples = int(meta["n_samples"])
        if self.want_msd:
            self.origin_valid = arrays["reducer_origin_valid"].astype(bool).copy()
            self.sample_index = int(meta["sample_index"])

    def destroy(self):
        self._tree.destroy()
