"""Bring your own DEM: per-particle dumps -> this project's Dataset (docs/ingest.md).

``python -m analysis.ingest FILES --species 1=light:1.0 2=heavy:3.0 --theta 25 --window 10
--out DIR`` reads LAMMPS / LIGGGHTS ``dump custom`` text (gzip or not, one file of many timesteps
or many files), MercuryDPM ``.data`` or extended XYZ (this engine's snapshots, OVITO and ASE
exports) and writes ``DIR/profiles.nc`` in the schema of docs/dataset.md: the runner's strips,
with the same partial-volume definition (``taichi_chute/strips.py``), windows and units, so that
``analysis`` and ``python -m analysis.report`` read it like a run of this engine.

Never imports Taichi: ``taichi_chute.io``, ``taichi_chute.strips``, ``taichi_chute.physics`` and
``taichi_chute.steploop.sizes`` (the runner's strip-count rule) are numpy-only.
"""
from .core import (DEFAULT_FIELDS, Options, Species, check_options, ingest, output_path,
                   parse_species_item, species_from_toml, write)
from .readers import FORMATS, IngestError, read_frames

__all__ = ["DEFAULT_FIELDS", "FORMATS", "IngestError", "Options", "Species", "check_options",
           "ingest", "output_path", "parse_species_item", "read_frames", "species_from_toml",
           "write"]
