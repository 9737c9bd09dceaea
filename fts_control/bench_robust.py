"""Command alias: ``python -m fts_control.bench_robust`` runs :mod:`fts_control.bench.robust` (the code is there)."""
import sys

from fts_control.bench.robust import main

if __name__ == "__main__":
    sys.exit(main())
