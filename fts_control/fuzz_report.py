"""Command alias: ``python -m fts_control.fuzz_report`` runs :mod:`fts_control.campaign.fuzz`."""
import sys

from fts_control.campaign.fuzz import main

if __name__ == "__main__":
    sys.exit(main())
