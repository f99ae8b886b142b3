"""Synthetic particle trajectories and writers of the formats ``analysis.ingest`` reads, for the
ingest tests. Numbers are written with ``repr`` (exact) unless a test says otherwise."""
from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np

BOX = (5.0, 5.0)          # flow x neutral, in d
DT = 1e-3                 # time step of the synthetic "engine"
EVERY = 100               # steps between frames: a sample interval of 0.1
DENSITY = {1: 1.0, 2: 3.0}


def trajectory(n=60, frames=7, seed=0):
    """``(types, frames)``: types 1 and 2 alternating; each frame a dict with step, ids
    (shuffled, as a parallel dump writes them), pos (y in [0.5, 7.5]: whole spheres above the
    base), vel, omega."""
    rng = np.random.default_rng(seed)
    types = np.where(np.arange(n) % 2 == 0, 1, 2)
    out = []
    for k in range(frames):
        order = rng.permutation(n)
        pos = np.column_stack([rng.random(n) * BOX[0], 0.5 + rng.random(n) * 7.0,
                               rng.random(n) * BOX[1]])
        out.append({"step": k * EVERY, "ids": order + 1, "pos": pos[order],
                    "vel": rng.normal(0, 1, (n, 3))[order],
                    "omega": rng.normal(0, 2, (n, 3))[order], "types": types[order]})
    return types, out


def _num(x) -> str:
    return repr(float(x))


def lammps_text(frames, *, columns=("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius",
                                    "mass", "omegax", "omegay", "omegaz"),
                box=None, flags="pp mm pp", length=1.0, speed=1.0, spin=1.0, normal_z=False,
                base=0.0, mass_unit=1.0) -> str:
    """``dump custom`` text of ``frames``; ``normal_z`` writes the depth on z (the neutral
    direction on y), ``length``/``speed``/``spin`` scale to other units, ``base`` shifts the
    depth axis."""
    out = []
    for fr in frames:
        pos = fr["pos"] * length
        vel, om = fr["vel"] * speed, fr["omega"] * spin
        lo = [0.0, -1.0 * length, 0.0]
        hi = [BOX[0] * length, 12.0 * length, BOX[1] * length]
        if normal_z:
            pos, vel, om = pos[:, [0, 2, 1]], vel[:, [0, 2, 1]], om[:, [0, 2, 1]]
            lo, hi = [lo[0], lo[2], lo[1]], [hi[0], hi[2], hi[1]]
            pos[:, 2] += base
            lo[2] += base
            hi[2] += base
        if box is not None:
            lo, hi = box(fr, lo, hi)
        cols = {"id": fr["ids"], "type": fr["types"], "x": pos[:, 0], "y": pos[:, 1],
                "z": pos[:, 2], "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
                "radius": np.full(len(pos), 0.5 * length),
                "mass": mass_unit * np.array([DENSITY.get(t, 1.0) * math.pi / 6
                                              for t in fr["types"]]),
                "omegax": om[:, 0], "omegay": om[:, 1], "omegaz": om[:, 2]}
        out.append(f"ITEM: TIMESTEP\n{fr['step']}\nITEM: NUMBER OF ATOMS\n{len(pos)}\n")
        out.append(f"ITEM: BOX BOUNDS {flags}\n" + "".join(
            f"{_num(a)} {_num(b)}\n" for a, b in zip(lo, hi)))
        out.append("ITEM: ATOMS " + " ".join(columns) + "\n")
        for i in range(len(pos)):
            out.append(" ".join(str(int(cols[c][i])) if c in ("id", "type") else
                                _num(cols[c][i]) for c in columns) + "\n")
    return "".join(out)


def write(path: Path, text: str) -> Path:
    path = Path(path)
    if path.suffix == ".gz":
        with gzip.open(path, "wt") as fh:
            fh.write(text)
    else:
        path.write_text(text)
    return path


def mercury_text(frames) -> str:
    """MercuryDPM 3-D ``.data``: particles in id order (MercuryDPM has no id column), info =
    the species index (type - 1)."""
    out = []
    for fr in frames:
        o = np.argsort(fr["ids"])
        pos, vel, om, ty = fr["pos"][o], fr["vel"][o], fr["omega"][o], fr["types"][o]
        t = fr["step"] * DT
        out.append(f"{len(pos)} {_num(t)} 0.0 -1.0 0.0 {_num(BOX[0])} 12.0 {_num(BOX[1])}\n")
        for i in range(len(pos)):
            row = list(pos[i]) + list(vel[i]) + [0.5, 0.0, 0.0, 0.0] + list(om[i]) + [ty[i] - 1]
            out.append(" ".join(_num(v) for v in row) + "\n")
    return "".join(out)
