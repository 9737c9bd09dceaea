"""Command alias: ``python -m fts_control.experiment`` runs :mod:`fts_control.tools.experiment`."""
import sys

from fts_control.tools.experiment import main

if __name__ == "__main__":
    sys.exit(main())
