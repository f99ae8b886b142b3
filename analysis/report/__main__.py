"""``python -m analysis.report RESULTS_DIR --out REPORT_DIR``."""
import sys

from .rendering import main

sys.exit(main())
