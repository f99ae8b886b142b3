"""``python -m analysis.report RESULTS_DIR --out REPORT_DIR``."""
import sys

from .cli import main

sys.exit(main())
