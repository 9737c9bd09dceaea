"""Command alias: ``python -m fts_control.report`` runs :mod:`fts_control.tools.report` (the code lives there)."""
import sys

from fts_control.tools.report import main

if __name__ == "__main__":
    sys.exit(main())
