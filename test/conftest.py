"""Shared set-up.  Tests run with the venv's python (see README).

The folders are the layers, and each folder is a pytest marker (``-m unit`` for the fast maths):

* ``test/unit``: the core and the tools offline, no DDS (seconds);
* ``test/node``: each node alone over real DDS, on a private domain;
* ``test/system``: the whole cell over real DDS (separate processes, composed, the campaign, colcon).
"""
import os
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (ROOT, HERE):            # the package from the source tree; rosutil for the DDS tests
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))
os.environ.setdefault("FTS_CONFIG_DIR", str(ROOT / "config"))

LAYERS = ("unit", "node", "system")


def pytest_collection_modifyitems(config, items):
    """Mark every test with its layer (the folder it is in)."""
    for item in items:
        layer = Path(str(item.fspath)).parent.name
        if layer in LAYERS:
            item.add_marker(getattr(pytest.mark, layer))


@pytest.fixture(autouse=True)
def _release_domains():
    """A test's ROS domain ids go back at its end (claimed by ``isolated_env``: one no other process holds)."""
    yield
    mod = sys.modules.get("fts_control.campaign.processes")
    if mod is not None:
        mod.release_domains()
