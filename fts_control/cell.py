"""Command alias: ``python -m fts_control.cell`` runs :mod:`fts_control.ros.cell` (the code lives there)."""
import sys

from fts_control.ros.cell import main

if __name__ == "__main__":
    sys.exit(main())
