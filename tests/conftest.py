"""Suite-wide isolation: the stage memory of ``sail_rig.reference`` goes to a temporary folder
(also for every sail-rig subprocess a test starts), never to the user's ~/.local/state."""

import os
import tempfile

import pytest


@pytest.fixture(scope="session", autouse=True)
def _stage_memory_in_a_temporary_folder():
    old = os.environ.get("SAIL_RIG_STATE_DIR")
    with tempfile.TemporaryDirectory(prefix="sail-rig-state-") as d:
        os.environ["SAIL_RIG_STATE_DIR"] = d
        yield d
    if old is None:
        os.environ.pop("SAIL_RIG_STATE_DIR", None)
    else:
        os.environ["SAIL_RIG_STATE_DIR"] = old
