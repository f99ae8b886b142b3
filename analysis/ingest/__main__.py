"""``python -m analysis.ingest FILES ... --species TYPE=NAME:DENSITY ... --theta DEG --window W
--out PATH``: see docs/ingest.md.

Exit status: 0 written; 2 bad input (one line on stderr naming the file or option and the
problem; nothing written: no output file, no temporary file); 1 other errors.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from .._toml import tomllib
from .core import Options, check_options, ingest, parse_species_item, species_from_toml, write
from .readers import FORMATS, IngestError

#: options an options file (--config) may set, with their types
_KEYS = {"format": str, "out": str, "ignore_types": list, "theta": float, "flow_axis": str,
         "normal_axis": str, "diameter": float, "gravity": float, "dt": float,
         "tilt_step": int, "tilt_time": float, "base": float, "base_type": str, "box_x": float,
         "box_z": float, "sample_interval": float, "window": float, "msd_lags": list,
         "strip_width": float, "strips": int, "fields": list, "title": str, "files": list,
         "arrangement": str}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m analysis.ingest",
        description="Turn per-particle dumps (LAMMPS/LIGGGHTS dump custom, MercuryDPM .data, "
                    "extended XYZ) into this project's Dataset (docs/dataset.md, docs/ingest.md).")
    p.add_argument("files", nargs="*", metavar="FILE",
                   help="dump files or quoted glob patterns, in time order ('dump/*.gz')")
    p.add_argument("--config", metavar="TOML", help="an options file: any option below by its "
                   "long name (theta = 25, msd_lags = [0.5, 1.0]) and a [species] table "
                   "(\"1\" = \"light:1.0\"); the command line wins")
    p.add_argument("--out", help="output: a .nc file, or a directory that gets profiles.nc")
    p.add_argument("--format", choices=("auto",) + FORMATS, help="default: from the content")
    p.add_argument("--species", nargs="+", metavar="TYPE=NAME:DENSITY",
                   help="every flowing type: its species name and density (any unit; the "
                        "Dataset's are relative to the lightest), e.g. 1=light:1.0 2=heavy:3.0")
    p.add_argument("--ignore-type", dest="ignore_types", action="append", metavar="TYPE",
                   help="a type that is not a flowing particle (a frozen base, walls): dropped "
                        "(repeatable)")
    p.add_argument("--theta", type=float, help="inclination in degrees (required)")
    p.add_argument("--flow-axis", choices=tuple("xyz"), help="the file's flow axis (default x)")
    p.add_argument("--normal-axis", choices=tuple("xyz"),
                   help="the file's axis normal to the base, pointing up (default y; z for "
                        "many LAMMPS chutes)")
    p.add_argument("--diameter", type=float, help="d, the length unit, in the file's length "
                   "unit (default: from the radius or diameter column)")
    p.add_argument("--gravity", type=float, help="g in the file's units (default 1)")
    p.add_argument("--dt", type=float, help="the file's time step, in its time unit: times are "
                   "timestep x dt (needed for LAMMPS dumps without ITEM: TIME)")
    p.add_argument("--tilt-step", type=int, help="the timestep of the tilt, where the flow "
                   "time starts (default 0)")
    p.add_argument("--tilt-time", type=float, help="the time of the tilt, in the file's time "
                   "unit (default 0)")
    p.add_argument("--base", type=float, help="height of the base's top on the normal axis, in "
                   "the file's length unit (default 0): y = 0 there")
    p.add_argument("--base-type", help="a type of frozen base particles: dropped, and the base's "
                   "top is their highest sphere top in the first frame")
    p.add_argument("--box-x", type=float, help="periodic length along the flow axis, file "
                   "units (default: the file's box)")
    p.add_argument("--box-z", type=float, help="periodic length along the neutral axis, file "
                   "units (default: the file's box)")
    p.add_argument("--sample-interval", type=float, help="in sqrt(d/g) (default: the frames' "
                   "spacing)")
    p.add_argument("--window", type=float, help="averaging window in sqrt(d/g), a whole number "
                   "of sample intervals (required)")
    p.add_argument("--msd-lags", type=float, nargs="+", metavar="LAG",
                   help="MSD lag times in sqrt(d/g) (adds msd_y; needs an id column)")
    p.add_argument("--strip-width", type=float, help="in d (default 1)")
    p.add_argument("--strips", type=int, help="number of strips (default: the runner's rule, "
                   "the bed at packing 0.5 plus 3 d)")
    p.add_argument("--fields", nargs="+", help="sampling fields (default: all a dump gives: "
                   "packing_fraction particle_count velocity granular_temperature "
                   "center_of_mass kinetic_energy, and msd with --msd-lags)")
    p.add_argument("--title", help="the Dataset's title attribute")
    p.add_argument("--arrangement", help="the initial arrangement, as the runner's "
                   "scene.arrangement (mixed, heavy_near_base, light_near_base, tagged): the "
                   "report groups runs by it")
    return p


def options_from(args, argv) -> Options:
    values = {}
    species = []
    if args.config:
        try:
            with open(args.config, "rb") as fh:
                doc = tomllib.load(fh)
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise IngestError(args.config, f"unreadable options file ({e})") from None
        for k, v in doc.items():
            if k == "species":
                if not isinstance(v, dict):
                    raise IngestError(args.config, "species: expected a table")
                species = species_from_toml(v, args.config)
                continue
            if k not in _KEYS:
                raise IngestError(args.config, f"unknown option {k!r}; allowed: species, "
                                               + ", ".join(sorted(_KEYS)))
            typ = _KEYS[k]
            ok = isinstance(v, list) if typ is list else (
                isinstance(v, (int, float)) and not isinstance(v, bool) if typ is float else
                isinstance(v, typ) and not isinstance(v, bool))
            if not ok:
                raise IngestError(args.config, f"{k}: expected {typ.__name__}, got {v!r}")
            values[k] = float(v) if typ is float else v
    for k in _KEYS:
        v = getattr(args, k, None)
        if v is not None and not (k == "files" and v == []):
            values[k] = v
    if args.species:
        species = [parse_species_item(s) for s in args.species]
    for k in ("ignore_types", "files"):
        if k in values:
            values[k] = [str(x) for x in values[k]]
    if "msd_lags" in values:
        values["msd_lags"] = [float(x) for x in values["msd_lags"]]
    if not values.get("files"):
        raise IngestError("FILE", "no input file given")
    return Options(species=species, command="python -m analysis.ingest " + shlex.join(argv),
                   **values)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        o = options_from(args, argv)
        if o.out is None:
            raise IngestError("--out", "required: the .nc file or directory to write")
        check_options(o)
        ds, summary = ingest(o)
        path = write(ds, o.out)
    except IngestError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    extra = (f"; {summary['unused_samples']} samples after the last whole window not used"
             if summary["unused_samples"] else "")
    print(f"wrote {path}: {summary['windows']} windows of {ds.attrs['window']:g} from "
          f"{summary['samples']} samples ({summary['frames']} frames in {summary['files']} "
          f"{summary['format']} files){extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
