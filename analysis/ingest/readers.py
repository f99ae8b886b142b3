"""Frame readers: LAMMPS / LIGGGHTS ``dump custom`` text, MercuryDPM ``.data`` and extended XYZ.

Each reader yields :class:`Frame` objects in the file's own units and axes; the conversion to
this project's frame and units is the caller's (analysis/ingest/core.py). A reader raises
:class:`IngestError` naming the file and the problem as soon as it meets one: a block with fewer
atom lines than its header says, a line cut off, a missing column, a triclinic box.
"""
from __future__ import annotations

import glob
import gzip
import os
import re
import zlib
from dataclasses import dataclass, field
from typing import Dict, Iterator, List, Optional

import numpy as np

FORMATS = ("lammps", "mercury", "xyz")


class IngestError(ValueError):
    """Bad input: ``str(e)`` is the one line the command prints (``PATH: problem``)."""

    def __init__(self, where: str, problem: str):
        self.where = str(where)
        self.problem = problem
        super().__init__(f"{where}: {problem}")


@dataclass
class Frame:
    path: str
    index: int                      # frame number within its file, from 0
    step: Optional[int]             # the file's timestep number, if it has one
    time: Optional[float]           # the file's time, if it has one (file units)
    n: int
    types: np.ndarray               # str, one per particle
    pos: np.ndarray                 # (n, 3), file axes and units
    vel: Optional[np.ndarray] = None
    omega: Optional[np.ndarray] = None
    radius: Optional[np.ndarray] = None
    mass: Optional[np.ndarray] = None
    ids: Optional[np.ndarray] = None
    box_lo: Optional[np.ndarray] = None
    box_hi: Optional[np.ndarray] = None
    #: per file axis: True periodic, False not, None unknown
    periodic: List[Optional[bool]] = field(default_factory=lambda: [None, None, None])

    def label(self) -> str:
        if self.step is not None:
            return f"step {self.step}"
        if self.time is not None:
            return f"time {self.time!r}"
        return f"frame {self.index}"


# ---- files --------------------------------------------------------------------------------

def _natural_key(path: str):
    # dump.200.gz before dump.1000.gz: LAMMPS writes the timestep unpadded unless told
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path)]


def expand_files(patterns: List[str]) -> List[str]:
    """The files named by ``patterns`` (paths or quoted globs), each pattern's matches in natural
    order, patterns in the order given; duplicates once."""
    out: List[str] = []
    for p in patterns:
        if any(c in p for c in "*?["):
            hits = sorted((h for h in glob.glob(p) if os.path.isfile(h)), key=_natural_key)
            if not hits:
                raise IngestError(p, "the pattern matches no file")
        else:
            if not os.path.isfile(p):
                raise IngestError(p, "not a file" if os.path.exists(p) else "no such file")
            hits = [p]
        out.extend(h for h in hits if h not in out)
    if not out:
        raise IngestError("FILES", "no input file given")
    return out


def _open(path: str):
    return gzip.open(path, "rb") if path.endswith(".gz") else open(path, "rb")


def detect_format(path: str) -> str:
    try:
        with _open(path) as fh:
            for raw in fh:
                line = raw.strip()
                if line:
                    break
            else:
                raise IngestError(path, "the file is empty")
    except (OSError, EOFError, zlib.error) as e:
        raise IngestError(path, f"unreadable ({type(e).__name__}: {e})") from None
    if line.startswith(b"ITEM:"):
        return "lammps"
    tokens = line.split()
    if len(tokens) == 1 and tokens[0].isdigit():
        return "xyz"
    try:
        [float(t) for t in tokens]
    except ValueError:
        tokens = []
    if len(tokens) in (6, 8):
        return "mercury"
    raise IngestError(path, "cannot tell its format (not a LAMMPS dump, MercuryDPM .data or "
                            "extended XYZ file); give --format lammps|mercury|xyz")


def read_frames(paths: List[str], fmt: str) -> Iterator[Frame]:
    reader = {"lammps": _lammps_frames, "mercury": _mercury_frames, "xyz": _xyz_frames}[fmt]
    for p in paths:
        try:
            yield from reader(p)
        except (EOFError, zlib.error, gzip.BadGzipFile) as e:
            raise IngestError(p, f"truncated or corrupt gzip stream ({e})") from None
        except OSError as e:
            raise IngestError(p, f"unreadable ({type(e).__name__}: {e})") from None


def _block(fh, n: int, path: str, what: str) -> List[bytes]:
    """The next ``n`` lines, each whole: a missing line or one without its newline (a file cut
    off mid-write) is a truncated file."""
    lines = []
    for _ in range(n):
        ln = fh.readline()
        if not ln:
            break
        lines.append(ln)
    bad = next((i for i, ln in enumerate(lines) if ln.startswith(b"ITEM:")), None)
    if bad is not None or len(lines) < n:
        have = bad if bad is not None else len(lines)
        raise IngestError(path, f"truncated: {what} has {have} atom lines, its header says {n}")
    if not lines[-1].endswith(b"\n"):
        raise IngestError(path, f"truncated: the last line of {what} is cut off (no newline)")
    return lines


def _numbers(lines: List[bytes], ncols: int, path: str, what: str) -> np.ndarray:
    try:
        a = np.array(b"".join(lines).split(), dtype=np.float64)
    except ValueError:
        raise IngestError(path, f"{what}: a non-numeric value in the atom lines") from None
    if a.size != len(lines) * ncols:
        counts = [len(ln.split()) for ln in lines]
        i = next(k for k, c in enumerate(counts) if c != ncols)
        raise IngestError(path, f"{what}: atom line {i + 1} has {counts[i]} values, the "
                                f"header names {ncols} columns (a cut-off or malformed line)")
    return a.reshape(len(lines), ncols)


# ---- LAMMPS / LIGGGHTS dump custom ----------------------------------------------------------

def _lammps_frames(path: str) -> Iterator[Frame]:
    with _open(path) as fh:
        k = 0
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.strip():
                continue
            step = time = natoms = None
            lo = hi = None
            periodic: List[Optional[bool]] = [None, None, None]
            while True:
                if not line.startswith(b"ITEM:"):
                    raise IngestError(path, f"frame {k}: expected an ITEM: line, got "
                                            f"{line[:60]!r} (an atom line beyond the count "
                                            "its header gives, or not a dump custom file)")
                item = line[5:].strip().decode("ascii", "replace")
                if item == "TIMESTEP":
                    step = _int_line(fh, path, "ITEM: TIMESTEP")
                elif item == "TIME":
                    time = _float_line(fh, path, "ITEM: TIME")
                elif item == "UNITS":
                    fh.readline()
                elif item == "NUMBER OF ATOMS":
                    natoms = _int_line(fh, path, "ITEM: NUMBER OF ATOMS")
                elif item.startswith("BOX BOUNDS"):
                    words = item.split()[2:]
                    if words[:3] == ["xy", "xz", "yz"]:
                        raise IngestError(path, f"step {step}: a triclinic box (xy xz yz): "
                                                "the strip reduction needs an orthogonal box")
                    flags = words[-3:] if len(words) >= 3 else [None] * 3
                    periodic = [None if f is None else f == "pp" for f in flags]
                    rows = _block(fh, 3, path, f"step {step}: BOX BOUNDS")
                    b = _numbers(rows, 2, path, f"step {step}: BOX BOUNDS")
                    lo, hi = b[:, 0].copy(), b[:, 1].copy()
                elif item.startswith("ATOMS"):
                    columns = item.split()[1:]
                    break
                else:
                    raise IngestError(path, f"step {step}: unknown item {item!r}")
                line = fh.readline()
                if not line:
                    raise IngestError(path, f"truncated: step {step} ends before its ATOMS "
                                            "block")
            if natoms is None or step is None:
                raise IngestError(path, f"frame {k}: no TIMESTEP or NUMBER OF ATOMS item")
            what = f"step {step}"
            a = _numbers(_block(fh, natoms, path, what), len(columns), path, what) \
                if natoms else np.zeros((0, len(columns)))
            yield _lammps_frame(path, k, step, time, a, columns, lo, hi, periodic)
            k += 1


def _int_line(fh, path, what) -> int:
    ln = fh.readline()
    try:
        return int(ln.split()[0])
    except (ValueError, IndexError):
        raise IngestError(path, f"truncated or malformed: {what} is followed by {ln[:40]!r}") \
            from None


def _float_line(fh, path, what) -> float:
    ln = fh.readline()
    try:
        return float(ln.split()[0])
    except (ValueError, IndexError):
        raise IngestError(path, f"truncated or malformed: {what} is followed by {ln[:40]!r}") \
            from None


_LAMMPS_POS = (("x", "y", "z"), ("xu", "yu", "zu"), ("xs", "ys", "zs"), ("xsu", "ysu", "zsu"))


def _lammps_frame(path, k, step, time, a, columns, lo, hi, periodic) -> Frame:
    col = {c: i for i, c in enumerate(columns)}
    what = f"step {step}"

    def vec(names, required=None):
        if all(n in col for n in names):
            return a[:, [col[n] for n in names]]
        if required:
            missing = [n for n in names if n not in col]
            raise IngestError(path, f"{what}: no {' '.join(missing)} column ({required}); "
                                    f"the dump has: {' '.join(columns)}")
        return None

    if "type" not in col:
        raise IngestError(path, f"{what}: no type column (species come from it); the dump "
                                f"has: {' '.join(columns)}")
    pos = None
    for names in _LAMMPS_POS:
        pos = vec(names)
        if pos is not None:
            if names[0].startswith("xs"):
                if lo is None:
                    raise IngestError(path, f"{what}: scaled positions without a box")
                pos = lo + pos * (hi - lo)
            break
    if pos is None:
        raise IngestError(path, f"{what}: no positions (x y z, xu yu zu or xs ys zs); the dump "
                                f"has: {' '.join(columns)}")
    vel = vec(("vx", "vy", "vz"), required="velocities are needed for every profile but the "
                                            "packing fraction")
    radius = None
    if "radius" in col:
        radius = a[:, col["radius"]]
    elif "diameter" in col:
        radius = 0.5 * a[:, col["diameter"]]
    types = np.array([_type_name(t) for t in a[:, col["type"]]]) if len(a) else \
        np.zeros(0, dtype=str)
    return Frame(path=path, index=k, step=step, time=time, n=len(a), types=types, pos=pos,
                 vel=vel, omega=vec(("omegax", "omegay", "omegaz")), radius=radius,
                 mass=a[:, col["mass"]] if "mass" in col else None,
                 ids=a[:, col["id"]].astype(np.int64) if "id" in col else None,
                 box_lo=lo, box_hi=hi, periodic=periodic)


def _type_name(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


# ---- MercuryDPM .data -----------------------------------------------------------------------

def _mercury_frames(path: str) -> Iterator[Frame]:
    """3-D ``.data``: a header ``N time xmin ymin zmin xmax ymax zmax``, then N lines ``x y z vx vy
    vz radius alpha beta gamma omega_x omega_y omega_z info`` (info: the species index unless the
    driver set it). No particle ids: particles are matched by their order in the file."""
    with _open(path) as fh:
        k = 0
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.strip():
                continue
            head = line.split()
            if len(head) == 6:
                raise IngestError(path, "a 2-D MercuryDPM .data file: the chute is 3-D")
            try:
                if len(head) != 8:
                    raise ValueError
                n = int(head[0])
                t = float(head[1])
                box = np.array([float(v) for v in head[2:]])
            except ValueError:
                raise IngestError(path, f"frame {k}: expected a header 'N time xmin ymin zmin "
                                        f"xmax ymax zmax', got {line[:60]!r} (a frame with "
                                        "more particle lines than its header says?)") from None
            what = f"frame {k} (time {t!r})"
            a = _numbers(_block(fh, n, path, what), 14, path, what) if n else np.zeros((0, 14))
            types = np.array([_type_name(v) for v in a[:, 13]]) if n else np.zeros(0, str)
            yield Frame(path=path, index=k, step=None, time=t, n=n, types=types,
                        pos=a[:, 0:3], vel=a[:, 3:6], omega=a[:, 10:13], radius=a[:, 6],
                        ids=np.arange(n), box_lo=box[:3], box_hi=box[3:])
            k += 1


# ---- extended XYZ ---------------------------------------------------------------------------

_KV = re.compile(r'(\w+)=(?:"([^"]*)"|(\S+))')
_POS = ("pos", "positions", "Position")
_VEL = ("velo", "vel", "velocities", "Velocity")
_OMEGA = ("omega", "angular_velocity", "Angular Velocity")
_TYPE = ("type", "species", "Particle Type")
_RADIUS = ("radius", "radii", "Radius")
_MASS = ("mass", "masses", "Mass")
_ID = ("id", "Particle Identifier")


def _xyz_frames(path: str) -> Iterator[Frame]:
    """This engine's snapshots (taichi_chute/snapshot.py), OVITO's and ASE's exports: ``pos``,
    ``velo`` (or ASE's ``momenta`` with ``masses``), ``type`` or ``species``, ``radius``,
    ``mass``/``masses``, ``omega``, ``id``; ``Lattice`` (orthogonal), ``Origin``, ``pbc``,
    ``Time``, ``step``."""
    with _open(path) as fh:
        k = 0
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.strip():
                continue
            try:
                n = int(line.split()[0])
            except ValueError:
                raise IngestError(path, f"frame {k}: expected the particle count, got "
                                        f"{line[:60]!r} (a frame with more lines than its "
                                        "count says?)") from None
            comment = fh.readline()
            if not comment.endswith(b"\n"):
                raise IngestError(path, f"truncated: frame {k} ends in its comment line")
            info = {m.group(1): m.group(2) if m.group(2) is not None else m.group(3)
                    for m in _KV.finditer(comment.decode("utf-8", "replace"))}
            what = f"frame {k}"
            lines = _block(fh, n, path, what)
            yield _xyz_frame(path, k, n, info, lines)
            k += 1


def _xyz_frame(path, k, n, info, lines) -> Frame:
    what = f"frame {k}"
    spec = info.get("Properties", "species:S:1:pos:R:3")
    parts = spec.split(":")
    if len(parts) % 3:
        raise IngestError(path, f"{what}: malformed Properties={spec}")
    cols: Dict[str, tuple] = {}
    c = 0
    for name, kind, width in zip(parts[::3], parts[1::3], parts[2::3]):
        w = int(width)
        cols[name] = (c, w, kind)
        c += w
    rows = [ln.split() for ln in lines]
    bad = next((i for i, r in enumerate(rows) if len(r) != c), None)
    if bad is not None:
        raise IngestError(path, f"{what}: particle line {bad + 1} has {len(rows[bad])} values, "
                                f"Properties names {c} (a cut-off or malformed line)")
    table = np.array(rows, dtype=str).reshape(n, c)

    def get(names, numeric=True):
        for nm in names:
            if nm in cols:
                i, w, kind = cols[nm]
                block = table[:, i:i + w]
                try:
                    block = block.astype(np.float64) if numeric else block
                except ValueError:
                    raise IngestError(path, f"{what}: non-numeric values in column "
                                            f"{nm}") from None
                return block[:, 0] if w == 1 else block
        return None

    pos = get(_POS)
    if pos is None:
        raise IngestError(path, f"{what}: no positions (a pos column); Properties={spec}")
    types = get(_TYPE, numeric=False)
    if types is None:
        raise IngestError(path, f"{what}: no type or species column (species come from it); "
                                f"Properties={spec}")
    mass = get(_MASS)
    vel = get(_VEL)
    if vel is None and "momenta" in cols:
        if mass is None:
            raise IngestError(path, f"{what}: momenta without masses give no velocities")
        vel = get(("momenta",)) / mass[:, None]
    if vel is None:
        raise IngestError(path, f"{what}: no velocities (velo, vel or momenta with masses); "
                                f"Properties={spec}")
    ids = get(_ID)
    lo = hi = None
    periodic: List[Optional[bool]] = [None, None, None]
    if "Lattice" in info:
        try:
            L = np.array([float(v) for v in info["Lattice"].split()]).reshape(3, 3)
        except ValueError:
            raise IngestError(path, f"{what}: malformed Lattice") from None
        off = L - np.diag(np.diag(L))
        if np.any(np.abs(off) > 1e-12 * np.abs(np.diag(L)).max()):
            raise IngestError(path, f"{what}: a non-orthogonal Lattice: the strip reduction "
                                    "needs an orthogonal box")
        lo = np.zeros(3)
        if "Origin" in info:
            lo = np.array([float(v) for v in info["Origin"].split()])
        hi = lo + np.diag(L)
        periodic = [True, True, True]
    if "pbc" in info:
        periodic = [f.upper() in ("T", "TRUE", "1") for f in info["pbc"].split()]
    step = next((info[k2] for k2 in ("step", "Timestep", "timestep") if k2 in info), None)
    time = next((info[k2] for k2 in ("Time", "time") if k2 in info), None)
    try:
        step = None if step is None else int(step)
        time = None if time is None else float(time)
    except ValueError:
        raise IngestError(path, f"{what}: malformed step or Time") from None
    return Frame(path=path, index=k, step=step, time=time, n=n, types=np.asarray(types, str),
                 pos=pos.reshape(n, 3), vel=vel.reshape(n, 3),
                 omega=None if get(_OMEGA) is None else get(_OMEGA).reshape(n, 3),
                 radius=get(_RADIUS), mass=mass,
                 ids=None if ids is None else ids.astype(np.int64), box_lo=lo, box_hi=hi,
                 periodic=periodic)


__all__ = ["Frame", "IngestError", "FORMATS", "expand_files", "detect_format", "read_frames"]
