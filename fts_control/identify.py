"""Command alias: ``python -m fts_control.identify`` runs :mod:`fts_control.tools.identify` (the code lives there)."""
import sys

from fts_control.tools.identify import main

if __name__ == "__main__":
    sys.exit(main())
