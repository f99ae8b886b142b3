"""Particle snapshots as extended XYZ, for OVITO, ParaView (through OVITO or ASE) and ASE.

One file per snapshot, ``OUTPUT/snapshots/snapshot_NNNNNN.xyz`` (NNNNNN = flow time / interval),
written atomically; OVITO and ParaView load a numbered series as one animation. The header line
carries::

    Lattice="Lx 0 0 0 Ly 0 0 0 Lz" Origin="0 y0 0" pbc="T F T" Time=... step=... theta=...
    Properties=id:I:1:type:S:1:pos:R:3:velo:R:3:omega:R:3:radius:R:1:mass:R:1:masses:R:1:momenta:R:3

x (flow) and z (neutral) are periodic with the box lengths; the cell's y extent covers every
particle written (y is not periodic). OVITO and ASE name the same quantities differently, so the
mass and the velocity are written in both readers' names:

* OVITO's XYZ importer maps ``id`` -> Particle Identifier, ``type`` -> Particle Type (by species
  name), ``pos`` -> Position, ``velo`` -> Velocity, ``omega`` -> Angular Velocity, ``radius`` ->
  Radius and ``mass`` -> Mass; ``masses`` and ``momenta`` become custom properties.
* ``ase.io.read`` maps ``pos`` -> positions and keeps every other column under its own name in
  ``atoms.arrays``; ``Atoms.get_masses`` reads ``masses`` and ``get_velocities`` is
  ``momenta / masses`` (m v written exactly, so v comes back to the last bit or one ulp), and
  ``arrays["omega"]``, ``arrays["radius"]``, ``arrays["type"]`` hold spin, radius and species.

The species name goes in ``type`` rather than ``species`` because ASE reads a ``species``
column as chemical symbols and rejects names such as "light"; with ``type`` every atom is "X".
Fixed base particles (optional) have type ``base``, zero velocity and ids after the flowing ones.
Units as everywhere: d, sqrt(d/g), sqrt(g d), masses of the lightest particle.
"""
from __future__ import annotations

import io
import os
from typing import Optional, Sequence

import numpy as np

from .io import write_text_atomic

SNAPSHOT_DIR = "snapshots"
PROPERTIES = ("id:I:1:type:S:1:pos:R:3:velo:R:3:omega:R:3:radius:R:1:mass:R:1:masses:R:1:"
              "momenta:R:3")
#: Properties name -> the standard property OVITO's XYZ importer maps it to (its column names,
#: ovito XYZImporter::mapVariableToProperty); the others are custom properties there
OVITO_PROPERTIES = {"id": "Particle Identifier", "type": "Particle Type", "pos": "Position",
                    "velo": "Velocity", "omega": "Angular Velocity", "radius": "Radius",
                    "mass": "Mass"}
#: Properties name -> what ase.io.read makes of it (ase.io.extxyz; Atoms getters)
ASE_PROPERTIES = {"pos": "positions (get_positions)", "masses": "masses (get_masses)",
                  "momenta": "momenta (get_momenta; get_velocities = momenta / masses)"}
BASE_TYPE = "base"


def snapshot_path(directory: str, index: int) -> str:
    return os.path.join(directory, SNAPSHOT_DIR, f"snapshot_{int(index):06d}.xyz")


def extxyz_text(positions, velocities, omegas, species, species_names: Sequence[str],
                radius, mass, box_x: float, box_z: float, *, time: float, step: int,
                theta: float, base_positions=None, base_radius: float = 0.5,
                base_mass: Optional[float] = None) -> str:
    """The extended XYZ text of one frame (numbers written with repr precision: exact)."""
    pos = np.asarray(positions, float).reshape(-1, 3)
    vel = np.asarray(velocities, float).reshape(-1, 3)
    om = np.asarray(omegas, float).reshape(-1, 3)
    sp = np.asarray(species, int).reshape(-1)
    radius = np.asarray(radius, float)
    mass = np.asarray(mass, float)
    names = [str(s) for s in species_names]
    for nm in names + [BASE_TYPE]:
        if not nm or any(c.isspace() for c in nm) or '"' in nm:
            raise ValueError(f"species name {nm!r} cannot be written to extended XYZ "
                             "(no spaces or quotes)")
    if BASE_TYPE in names:
        raise ValueError(f"species name {BASE_TYPE!r} is reserved for base particles")
    n = len(pos)
    base = np.zeros((0, 3)) if base_positions is None else np.asarray(base_positions,
                                                                      float).reshape(-1, 3)
    nb = len(base)
    ids = np.arange(n + nb)
    allpos = np.concatenate([pos, base])
    allvel = np.concatenate([vel, np.zeros((nb, 3))])
    allom = np.concatenate([om, np.zeros((nb, 3))])
    types = [names[s] for s in sp] + [BASE_TYPE] * nb
    rad = np.concatenate([radius[sp], np.full(nb, float(base_radius))])
    # a fixed base particle has no mass in the dynamics; write the lightest particle's
    # (unit) mass unless told otherwise, so viewers that size by mass see something sensible
    m = np.concatenate([mass[sp], np.full(nb, 1.0 if base_mass is None else float(base_mass))])
    if len(allpos):
        y_lo = float(np.min(allpos[:, 1] - rad)) if len(allpos) else 0.0
        y_hi = float(np.max(allpos[:, 1] + rad))
    else:
        y_lo, y_hi = 0.0, 1.0
    header = (f'Lattice="{box_x!r} 0.0 0.0 0.0 {y_hi - y_lo!r} 0.0 0.0 0.0 {box_z!r}" '
              f'Origin="0.0 {y_lo!r} 0.0" pbc="T F T" Properties={PROPERTIES} '
              f"Time={float(time)!r} step={int(step)} theta={float(theta)!r} "
              f"units=d,sqrt(d/g),m_lightest")
    buf = io.StringIO()
    buf.write(f"{n + nb}\n{header}\n")
    cols = np.column_stack([allpos, allvel, allom, rad, m, m, m[:, None] * allvel])
    for i in range(n + nb):
        r = cols[i]
        buf.write(f"{ids[i]} {types[i]} " + " ".join(repr(float(x)) for x in r) + "\n")
    return buf.getvalue()


def write_snapshot(directory: str, index: int, sim, *, include_base: bool = False) -> str:
    """Write the current state of ``sim`` (a taichi_chute.Simulation) as snapshot ``index``
    under ``directory``/snapshots/ atomically; returns the path."""
    s = sim.state()
    cfg = sim.config
    t = sim.tables
    text = extxyz_text(
        s["positions"], s["velocities"], s["omegas"], s["species"], sim.species_names,
        0.5 * t.diameter, t.mass, cfg.scene.box_x, cfg.scene.box_z, time=sim.flow_time,
        step=sim.step_count, theta=sim.theta,
        base_positions=s["base_positions"] if include_base else None,
        base_radius=sim.engine.base_radius)
    path = snapshot_path(directory, index)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_text_atomic(path, text)
    return path


__all__ = ["extxyz_text", "write_snapshot", "snapshot_path", "SNAPSHOT_DIR", "PROPERTIES",
           "OVITO_PROPERTIES", "ASE_PROPERTIES"]
