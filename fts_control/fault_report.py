"""Command alias: ``python -m fts_control.fault_report`` runs :mod:`fts_control.campaign.report`."""
import sys

from fts_control.campaign.report import main

if __name__ == "__main__":
    sys.exit(main())
