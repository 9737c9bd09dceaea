"""Command alias: ``python -m fts_control.bench_core`` runs :mod:`fts_control.bench.core` (the code lives there)."""
import sys

from fts_control.bench.core import main

if __name__ == "__main__":
    sys.exit(main())
