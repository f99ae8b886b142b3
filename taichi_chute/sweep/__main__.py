"""``python -m taichi_chute.sweep``: see the package docstring."""
import sys

from .cli import main

sys.exit(main())
