"""On-the-fly reductions to strips (Taichi kernels), accumulated over averaging windows.

Like LAMMPS ``fix ave/chunk`` with ``norm all``: every sample adds numerators and denominators to
per-strip accumulators; a window's value is the ratio of the sums.

Parallel over particles and deterministic: the particles are cut into a fixed number of index
blocks (a function of n only, never of the thread count); one thread sums its block serially into
its own partial sums, touching only the strips each particle overlaps, and the partials are then
added block by block in index order. Sums are therefore the same on every run and on every
backend's thread layout, the work is O(n + blocks x strips), and a resumed run reproduces an
uninterrupted one bit for bit.

Partial volumes: a sphere of radius R centred at y_c and a strip [y1, y2], with
a = max(y1 - y_c, -R), b = min(y2 - y_c, R): V = pi (R^2 (b - a) - (b^3 - a^3)/3) if b > a. The
formula is ``taichi_chute/strips.py``'s, compiled here as a ``ti.func``; analysis.ingest runs the
same definition on numpy arrays.

Stress (compressive positive): sigma = (1/V_strip) [sum_i f_ik m_i dv dv + sum_c g_ck F_ij r_ij],
with f_ik the fraction of particle i's volume in strip k, dv = v_i - v_mix(strip), F_ij the force on
i from j, r_ij = x_i - x_j and g_ck the fraction of the branch vector's y-extent inside the strip.
F_ij is the force the engine applied in the step that produced the sampled state (it keeps the
contact forces of the last step of each ``step`` call when a stress is sampled); contacts with a
flat wall enter with the branch vector from the contact point on the wall, (0, y_i, 0).
"""
import math

import numpy as np

from ._ti import FieldTree, field, matrix_field, np_real, ti, vector_field
from .steploop.sizes import REDUCTION_BLOCK_SIZE
from .strips import slab_volume_function

PI = math.pi
_slab_volume = ti.func(slab_volume_function(ti.max, ti.min, ti.select))


@ti.data_oriented
class StripReducer:
    #: particles per block: enough blocks to fill a GPU's threads at the study's sizes, few
    #: enough that adding the partials stays small next to the particle pass
    block_size = REDUCTION_BLOCK_SIZE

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
        if self.want_stress:
            engine.enable_contact_force_record()
        self.with_wall = bool(self.want_stress and engine.wall_force is not None)
        K, S, n = self.n_strips, self.S, engine.n
        self.n_blocks = max(1, -(-n // self.block_size))
        B = self.n_blocks
        R = engine.x.dtype if hasattr(engine.x, "dtype") else ti.f64
        fb = FieldTree()
        # per-block partial sums
        self.p_vol = field(R)
        self.p_mom = vector_field(3, R)
        self.p_count = field(R)
        fb.dense(ti.ijk, (B, K, S)).place(self.p_vol, self.p_mom, self.p_count)
        self.p_ysum = field(R)
        self.p_n = field(R)
        self.p_ke_t = field(R)
        self.p_ke_r = field(R)
        fb.dense(ti.ij, (B, S)).place(self.p_ysum, self.p_n, self.p_ke_t, self.p_ke_r)
        self.p_temp = field(R)
        self.p_stress = matrix_field(3, 3, R)
        fb.dense(ti.ij, (B, K)).place(self.p_temp, self.p_stress)
        # per-sample values
        self.s_vol = field(R)
        self.s_mom = vector_field(3, R)
        fb.dense(ti.ij, (K, S)).place(self.s_vol, self.s_mom)
        self.s_vmix = vector_field(3, R)
        fb.dense(ti.i, K).place(self.s_vmix)
        # window accumulators
        self.a_vol = field(R)
        self.a_mom = vector_field(3, R)
        self.a_count = field(R)
        fb.dense(ti.ij, (K, S)).place(self.a_vol, self.a_mom, self.a_count)
        self.a_temp = field(R)
        self.a_stress = matrix_field(3, 3, R)
        fb.dense(ti.i, K).place(self.a_temp, self.a_stress)
        self.a_com = field(R)
        self.a_ke_t = field(R)
        self.a_ke_r = field(R)
        fb.dense(ti.i, S).place(self.a_com, self.a_ke_t, self.a_ke_r)
        self.n_samples = 0
        if self.want_msd:
            L = len(self.lag_samples)
            self.n_origins = max(self.lag_samples) + 1
            self.o_y = field(R)
            self.o_strip = field(ti.i32)
            fb.dense(ti.ij, (self.n_origins, max(n, 1))).place(self.o_y, self.o_strip)
            self.a_msd = field(R)
            self.a_msd_n = field(R)
            fb.dense(ti.ijk, (L, K, S)).place(self.a_msd, self.a_msd_n)
            self.p_msd = field(R)
            self.p_msd_n = field(R)
            fb.dense(ti.ijk, (B, K, S)).place(self.p_msd, self.p_msd_n)
            self.origin_valid = np.zeros(self.n_origins, bool)
            self.sample_index = 0
            # origins are stored per slot (as saved in checkpoints, with the engine's slot
            # order): they follow the particles when the engine re-sorts its slots
            engine._reorder_hooks.append(self._reorder)
        self._tree = fb.finalize()
        self.reset()

    # ------------------------------------------------------------ kernels
    @ti.func
    def slab_volume(self, yc, R, y1, y2):
        return _slab_volume(yc, R, y1, y2)

    @ti.func
    def strip_of(self, y):
        """Strip holding height y, clamped to [-1, n_strips] (outside: no strip)."""
        return ti.min(ti.max(int(ti.floor(y / self.width)), -1), self.n_strips)

    @ti.func
    def block_range(self, b):
        return b * self.block_size, ti.min((b + 1) * self.block_size, self.e.n)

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
    def _partial_volumes(self):
        """Per block: partial volumes, volume-weighted momenta and counts per strip and
        species; heights, counts and kinetic energies per species."""
        for b in range(self.n_blocks):
            for k in range(self.n_strips):
                for s in range(self.S):
                    self.p_vol[b, k, s] = 0.0
                    self.p_mom[b, k, s] = ti.Vector([0.0, 0.0, 0.0])
                    self.p_count[b, k, s] = 0.0
            for s in range(self.S):
                self.p_ysum[b, s] = 0.0
                self.p_n[b, s] = 0.0
                self.p_ke_t[b, s] = 0.0
                self.p_ke_r[b, s] = 0.0
            i0, i1 = self.block_range(b)
            for i in range(i0, i1):
                s = self.e.species[i]
                yc = self.e.x[i][1]
                v = self.e.v[i]
                w = self.e.w[i]
                R = self.e.radius[s]
                k0 = ti.max(self.strip_of(yc - R), 0)
                k1 = ti.min(self.strip_of(yc + R), self.n_strips - 1)
                for k in range(k0, k1 + 1):
                    y1 = k * self.width
                    V = self.slab_volume(yc, R, y1, y1 + self.width)
                    if V > 0.0:
                        self.p_vol[b, k, s] += V
                        self.p_mom[b, k, s] += V * v
                kc = self.strip_of(yc)
                if 0 <= kc < self.n_strips:
                    self.p_count[b, kc, s] += 1.0
                self.p_ysum[b, s] += yc
                self.p_n[b, s] += 1.0
                self.p_ke_t[b, s] += 0.5 * self.e.mass[s] * v.dot(v)
                self.p_ke_r[b, s] += 0.5 / self.e.inv_inertia[s] * w.dot(w)

    @ti.kernel
    def _sum_volumes(self):
        for k in range(self.n_strips):
            vol = 0.0
            mom = ti.Vector([0.0, 0.0, 0.0])
            for s in range(self.S):
                sv = 0.0
                sm = ti.Vector([0.0, 0.0, 0.0])
                sc = 0.0
                for b in range(self.n_blocks):
                    sv += self.p_vol[b, k, s]
                    sm += self.p_mom[b, k, s]
                    sc += self.p_count[b, k, s]
                self.s_vol[k, s] = sv
                self.s_mom[k, s] = sm
                self.a_vol[k, s] += sv
                self.a_mom[k, s] += sm
                self.a_count[k, s] += sc
                vol += sv
                mom += sm
            vm = ti.Vector([0.0, 0.0, 0.0])
            if vol > 0.0:
                vm = mom / vol
            self.s_vmix[k] = vm
        for s in range(self.S):
            ysum = 0.0
            nsum = 0.0
            ket = 0.0
            ker = 0.0
            for b in range(self.n_blocks):
                ysum += self.p_ysum[b, s]
                nsum += self.p_n[b, s]
                ket += self.p_ke_t[b, s]
                ker += self.p_ke_r[b, s]
            if nsum > 0:
                self.a_com[s] += ysum / nsum
            self.a_ke_t[s] += ket
            self.a_ke_r[s] += ker

    @ti.func
    def add_branch(self, b, f, d, yc):
        """Add F (x) r over the strips the branch [yc - d_y, yc] crosses, each with the
        fraction of the branch's y-extent inside it."""
        lo = ti.min(yc, yc - d[1])
        hi = ti.max(yc, yc - d[1])
        if hi - lo > 1e-12:
            k0 = ti.max(self.strip_of(lo), 0)
            k1 = ti.min(self.strip_of(hi), self.n_strips - 1)
            for k in range(k0, k1 + 1):
                y1 = k * self.width
                g = ti.max(0.0, ti.min(hi, y1 + self.width) - ti.max(lo, y1)) / (hi - lo)
                if g > 0.0:
                    self.p_stress[b, k] += g * f.outer_product(d)
        else:
            k = self.strip_of(lo)
            if 0 <= k < self.n_strips:
                self.p_stress[b, k] += f.outer_product(d)

    @ti.kernel
    def _partial_fluctuations(self, nbr: ti.template(), half: ti.template(),
                              cf: ti.template(), wall_f: ti.template()):
        for b in range(self.n_blocks):
            for k in range(self.n_strips):
                self.p_temp[b, k] = 0.0
                self.p_stress[b, k] = ti.Matrix.zero(self.p_stress.dtype, 3, 3)
            i0, i1 = self.block_range(b)
            for i in range(i0, i1):
                s = self.e.species[i]
                Ri = self.e.radius[s]
                xi_pos = self.e.x[i]
                yc = xi_pos[1]
                vi = self.e.v[i]
                k0 = ti.max(self.strip_of(yc - Ri), 0)
                k1 = ti.min(self.strip_of(yc + Ri), self.n_strips - 1)
                for k in range(k0, k1 + 1):
                    y1 = k * self.width
                    V = self.slab_volume(yc, Ri, y1, y1 + self.width)
                    if V > 0.0:
                        dv = vi - self.s_vmix[k]
                        self.p_temp[b, k] += V * dv.dot(dv)
                        if ti.static(self.want_stress):
                            frac = V / (4.0 / 3.0 * PI * Ri * Ri * Ri)
                            self.p_stress[b, k] += frac * self.e.mass[s] * dv.outer_product(dv)
                if ti.static(self.want_stress):
                    # each pair once: the leading half of the row (j > i, base included)
                    for c in range(half[i]):
                        f = cf[i, c]
                        if f.dot(f) > 0.0:
                            j = nbr[i, c]
                            xj = ti.Vector([0.0, 0.0, 0.0])
                            if j < self.e.n:
                                xj = self.e.x[j]
                            else:
                                xj = self.e.xb[j - self.e.n]
                            d = self.e.min_image(xi_pos - xj)
                            self.add_branch(b, f, d, yc)
                    if ti.static(self.with_wall):
                        f = wall_f[i]
                        if f.dot(f) > 0.0:
                            self.add_branch(b, f, ti.Vector([0.0, yc, 0.0]), yc)

    @ti.kernel
    def _sum_fluctuations(self):
        for k in range(self.n_strips):
            temp = 0.0
            sig = ti.Matrix.zero(self.a_stress.dtype, 3, 3)
            for b in range(self.n_blocks):
                temp += self.p_temp[b, k]
                if ti.static(self.want_stress):
                    sig += self.p_stress[b, k]
            self.a_temp[k] += temp
            if ti.static(self.want_stress):
                self.a_stress[k] += sig

    @ti.kernel
    def _store_origin(self, o: ti.i32):
        for i in range(self.e.n):
            yc = self.e.x[i][1]
            self.o_y[o, i] = yc
            self.o_strip[o, i] = int(ti.floor(yc / self.width))

    @ti.kernel
    def _partial_msd(self, o: ti.i32):
        for b in range(self.n_blocks):
            for k in range(self.n_strips):
                for s in range(self.S):
                    self.p_msd[b, k, s] = 0.0
                    self.p_msd_n[b, k, s] = 0.0
            i0, i1 = self.block_range(b)
            for i in range(i0, i1):
                k = self.o_strip[o, i]
                if 0 <= k < self.n_strips:
                    s = self.e.species[i]
                    dy = self.e.x[i][1] - self.o_y[o, i]
                    self.p_msd[b, k, s] += dy * dy
                    self.p_msd_n[b, k, s] += 1.0

    @ti.kernel
    def _sum_msd(self, li: ti.i32):
        for k, s in ti.ndrange(self.n_strips, self.S):
            num = 0.0
            den = 0.0
            for b in range(self.n_blocks):
                num += self.p_msd[b, k, s]
                den += self.p_msd_n[b, k, s]
            self.a_msd[li, k, s] += num
            self.a_msd_n[li, k, s] += den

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
        self._partial_volumes()
        self._sum_volumes()
        if self.want_temperature or self.want_stress:
            nl = e.nl
            cf, wall_f = nl.nbr, nl.nbr  # placeholders when no stress is sampled
            if self.want_stress:
                if e.forces_recorded_at != e.step_count:
                    raise RuntimeError(
                        "the stress needs the contact forces of the step that produced this "
                        "state: step the engine after building the reducer (or restoring)")
                cf = nl.contact_force
                if e.wall_force is not None:
                    wall_f = e.wall_force
            self._partial_fluctuations(nl.nbr, nl.half, cf, wall_f)
            self._sum_fluctuations()
        if self.want_msd:
            # origin slots form a ring indexed by sample number; a lag of L samples pairs the
            # current state with the origin stored L samples ago
            t = self.sample_index
            self._store_origin(t % self.n_origins)
            self.origin_valid[t % self.n_origins] = True
            for li, L in enumerate(self.lag_samples):
                if t - L >= 0 and self.origin_valid[(t - L) % self.n_origins]:
                    self._partial_msd((t - L) % self.n_origins)
                    self._sum_msd(li)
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

    def _reorder(self, perm):
        n = len(perm)
        for fld in (self.o_y, self.o_strip):
            a = fld.to_numpy()
            a[:, :n] = a[:, :n][:, perm]
            fld.from_numpy(a)

    def destroy(self):
        if self.want_msd and self._reorder in self.e._reorder_hooks:
            self.e._reorder_hooks.remove(self._reorder)
        self._tree.destroy()
