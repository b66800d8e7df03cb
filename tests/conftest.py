"""Suite-wide isolation: the stage memory of ``sail_rig.reference`` goes to a temporary folder of each
test (also for every sail-rig subprocess it starts), never to the user's ~/.local/state, and never
carries over from one test to the next (emulators' pty paths are reused)."""

import pytest


@pytest.fixture(autouse=True)
def _stage_memory_in_a_temporary_folder(monkeypatch, tmp_path_factory):
    monkeypatch.setenv("SAIL_RIG_STATE_DIR", str(tmp_path_factory.mktemp("stage-memory")))
