"""Command alias: ``python -m fts_control.bench_realtime`` runs :mod:`fts_control.bench.realtime` (the code there)."""
import sys

from fts_control.bench.realtime import main

if __name__ == "__main__":
    sys.exit(main())
