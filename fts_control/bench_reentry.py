"""Command alias: ``python -m fts_control.bench_reentry`` runs :mod:`fts_control.bench.reentry` (the code is there)."""
import sys

from fts_control.bench.reentry import main

if __name__ == "__main__":
    sys.exit(main())
