"""Scene set-up (numpy only): bumpy base, initial lattice, species arrangements.

All randomness comes from one ``numpy.random.Generator`` seeded by ``scene.seed``, so a scene is
reproducible on every backend (``ti.random`` streams depend on backend and thread count).

Geometry: y = 0 is the top of the bumpy base. The base is a ``base_thickness`` slice of a random
dense packing of unit spheres; its centres lie in [-base_thickness - 0.5, -0.5], so the highest
base spheres touch y = 0. Gaps that a sphere could pass with less than ``base_seal`` overlap are
plugged with extra base spheres inside the slice.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: packing fraction of the generated random packing (between random loose 0.55 and close 0.64;
#: overlap removal converges quickly here and the result has no visible order)
BASE_PACKING_FRACTION = 0.60


@dataclass
class SceneArrays:
    positions: np.ndarray       # [N, 3]
    velocities: np.ndarray      # [N, 3]
    species: np.ndarray         # [N] int32
    base_positions: np.ndarray  # [Nb, 3]
    lattice_top: float          # highest initial centre


def random_dense_packing(box_x: float, box_y: float, box_z: float, rng: np.random.Generator,
                         packing_fraction: float = BASE_PACKING_FRACTION, tol: float = 1e-3,
                         max_iter: int = 20000) -> np.ndarray:
    """Random packing of unit spheres, periodic in all three directions.

    Random positions are relaxed by pairwise overlap removal (Jacobi sweeps with a KD-tree) until
    the largest overlap is below ``tol``. Deterministic for a given generator state.
    """
    box = np.array([box_x, box_y, box_z], float)
    n = int(round(packing_fraction * box.prod() / (np.pi / 6.0)))
    p = rng.random((n, 3)) * box
    for it in range(max_iter):
        p %= box
        tree = cKDTree(p, boxsize=box)
        pairs = tree.query_pairs(1.0, output_type="ndarray")
        if len(pairs) == 0:
            break
        i, j = pairs[:, 0], pairs[:, 1]
        d = p[i] - p[j]
        d -= box * np.round(d / box)
        r = np.linalg.norm(d, axis=1)
        overlap = 1.0 - r
        if overlap.max() < tol:
            break
        nrm = d / np.maximum(r, 1e-12)[:, None]
        # push slightly past contact so sweeps do not stall on the last few 1e-3 overlaps
        step = 0.5 * (overlap + 0.2 * tol)[:, None] * nrm * 0.9
        disp = np.zeros_like(p)
        np.add.at(disp, i, step)
        np.add.at(disp, j, -step)
        p += disp
    else:
        raise RuntimeError("random_dense_packing did not converge")
    return p % box


def bumpy_base(box_x: float, box_z: float, thickness: float, rng: np.random.Generator,
               seal: float = 0.0):
    """A ``thickness`` slice of a random dense packing, periodic in x and z, with its gaps
    plugged (:func:`seal_base`) so that crossing it needs an overlap of at least ``seal``."""
    depth = thickness + 3.0
    pack = random_dense_packing(box_x, depth, box_z, rng)
    y0 = 1.5
    keep = (pack[:, 1] >= y0) & (pack[:, 1] < y0 + thickness)
    base = pack[keep]
    base[:, 1] -= y0 + thickness + 0.5
    base, _ = seal_base(base, box_x, box_z, seal)
    order = np.lexsort((base[:, 0], base[:, 2], base[:, 1]))
    return base[order]


def _coverage(base: np.ndarray, level: float, box_x: float, box_z: float, radius: float,
              nx: int, nz: int) -> np.ndarray:
    """Grid cells (nx, nz) of the plane y = ``level`` that no sphere centre can cross without
    coming closer than ``radius`` to some base centre (3-d distance), shrunk by the cells'
    half diagonal so that a covered grid means a covered plane."""
    hx, hz = box_x / nx, box_z / nz
    shrink = 0.5 * np.hypot(hx, hz)
    covered = np.zeros((nx, nz), bool)
    gx = (np.arange(nx) + 0.5) * hx
    gz = (np.arange(nz) + 0.5) * hz
    for x, y, z in base:
        dy = level - y
        rho2 = radius * radius - dy * dy
        if rho2 <= 0.0:
            continue
        rho = np.sqrt(rho2) - shrink
        if rho <= 0.0:
            continue
        i0, i1 = int(np.floor((x - rho) / hx)), int(np.ceil((x + rho) / hx))
        k0, k1 = int(np.floor((z - rho) / hz)), int(np.ceil((z + rho) / hz))
        ii = np.arange(i0, i1 + 1)
        kk = np.arange(k0, k1 + 1)
        dx = gx[ii % nx] + (ii // nx) * box_x - x
        dz = gz[kk % nz] + (kk // nz) * box_z - z
        inside = dx[:, None] ** 2 + dz[None, :] ** 2 < rho * rho
        covered[np.ix_(ii % nx, kk % nz)] |= inside
    return covered


def seal_base(base: np.ndarray, box_x: float, box_z: float, min_overlap: float,
              resolution: float = 0.05):
    """Plug the holes of a bumpy base through which a unit sphere could fall.

    A thin slice of a random packing can leave gaps a little narrower than a diameter; a soft
    (k_n = 2e4) or fast particle squeezes through those (seen: 9 of 2800 particles lost from a
    16 d x 16 d chute within 200 time units). Among a few planes through the base, the one best
    covered is chosen: a particle whose centre crosses it must overlap some base sphere by at
    least ``min_overlap`` (in d). Where it would not, a base sphere is added in that plane at
    the centre of the largest gap, until none is left. Bases without such gaps are returned
    unchanged; added spheres sit inside the base (tops at y <= 0), so they touch only particles
    that enter a gap. Returns (base, number of spheres added).
    """
    if min_overlap <= 0.0 or len(base) == 0:
        return base, 0
    from scipy.ndimage import distance_transform_edt
    radius = 1.0 - min_overlap
    nx = max(int(np.ceil(box_x / resolution)), 8)
    nz = max(int(np.ceil(box_z / resolution)), 8)
    levels = np.linspace(base[:, 1].min(), base[:, 1].max(), 9)
    cover = [_coverage(base, lv, box_x, box_z, radius, nx, nz) for lv in levels]
    best = int(np.argmax([c.mean() for c in cover]))
    level, covered = float(levels[best]), cover[best]
    added = []
    while not covered.all():
        # centre of the largest gap (distance to the covered set, periodic via tiling)
        tiled = np.tile(~covered, (3, 3))
        dist = distance_transform_edt(tiled)[nx:2 * nx, nz:2 * nz]
        i, k = np.unravel_index(int(np.argmax(dist)), dist.shape)
        p = np.array([(i + 0.5) * box_x / nx, level, (k + 0.5) * box_z / nz])
        added.append(p)
        covered |= _coverage(p[None, :], level, box_x, box_z, radius, nx, nz)
        if len(added) > 10 * box_x * box_z:
            raise RuntimeError("seal_base: too many holes (base far too sparse)")
    if not added:
        return base, 0
    return np.concatenate([base, np.array(added)]), len(added)


def species_counts(n: int, fractions) -> np.ndarray:
    """Particle counts per species summing to n (largest remainder)."""
    f = np.asarray(fractions, float)
    raw = f * n
    counts = np.floor(raw).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(raw - counts), kind="stable")
    counts[order[:rest]] += 1
    return counts


def assign_species(n: int, fractions, densities, arrangement: str,
                   rng: np.random.Generator) -> np.ndarray:
    """Species index per lattice site; sites are ordered from the bottom up."""
    counts = species_counts(n, fractions)
    if arrangement == "mixed":
        labels = np.repeat(np.arange(len(counts)), counts)
        return rng.permutation(labels).astype(np.int32)
    if arrangement == "heavy_near_base":
        order = np.argsort(-np.asarray(densities, float), kind="stable")
    elif arrangement == "light_near_base":
        order = np.argsort(np.asarray(densities, float), kind="stable")
    elif arrangement == "tagged":
        order = np.arange(len(counts))  # species listed first sits at the bottom
    else:
        raise ValueError(f"scene.arrangement {arrangement!r} is not one of mixed, "
                         "heavy_near_base, light_near_base, tagged")
    labels = np.concatenate([np.full(counts[s], s) for s in order])
    return labels.astype(np.int32)


def lattice(n: int, box_x: float, box_z: float, spacing: float, y0: float) -> np.ndarray:
    """n sites of a cubic lattice filling x-z layers from y0 upward, bottom layer first."""
    nx = max(1, int(box_x // spacing))
    nz = max(1, int(box_z // spacing))
    sx, sz = box_x / nx, box_z / nz
    per_layer = nx * nz
    layers = -(-n // per_layer)
    k = np.arange(n)
    layer, rem = divmod(k, per_layer)
    iz, ix = divmod(rem, nx)
    return np.stack([(ix + 0.5) * sx, y0 + layer * spacing, (iz + 0.5) * sz], axis=1), layers


def build_scene(scene, rng: np.random.Generator | None = None) -> SceneArrays:
    """Base and initial flowing particles for a :class:`~taichi_chute.config.SceneConfig`."""
    rng = np.random.default_rng(scene.seed) if rng is None else rng
    dmax = max(s.diameter for s in scene.species)
    if scene.base == "bumpy":
        base = bumpy_base(scene.box_x, scene.box_z, scene.base_thickness, rng,
                          seal=scene.base_seal)
    else:
        base = np.zeros((0, 3))
    spacing = scene.lattice_spacing
    if min(scene.box_x / max(1, int(scene.box_x // spacing)),
           scene.box_z / max(1, int(scene.box_z // spacing)), spacing) <= dmax:
        raise ValueError(f"scene.lattice_spacing={spacing} must exceed the largest diameter "
                         f"{dmax} so the initial lattice has no contacts")
    pos, _ = lattice(scene.n_particles, scene.box_x, scene.box_z, spacing,
                     y0=0.5 * dmax + 0.5 * (spacing - dmax) + 0.05)
    species = assign_species(scene.n_particles, [s.fraction for s in scene.species],
                             [s.density for s in scene.species], scene.arrangement, rng)
    vel = rng.normal(0.0, scene.initial_speed, size=pos.shape)
    return SceneArrays(positions=pos, velocities=vel, species=species, base_positions=base,
                       lattice_top=float(pos[:, 1].max()))
