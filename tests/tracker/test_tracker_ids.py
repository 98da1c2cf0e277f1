"""The track id ledger: ids go on after a restart (even a crash), bad ledgers are refused."""

import json
import os
import subprocess
import sys

import pytest

from swarmtrack_shared.settings import ConfigError
from swarmtrack_tracker.ids import IdLedger


def test_ids_continue_across_runs_and_are_reserved_in_blocks(tmp_path):
    ledger = IdLedger.in_dir(tmp_path, "rig0", block=10)
    assert ledger.first_id() == 1
    assert json.loads(ledger.path.read_text())["next_free_id"] == 11  # reserved before any id is used
    for next_id in range(2, 11):  # ids 1..9 handed out: still inside the block, no write
        ledger.reserve(next_id)
    assert ledger.ceiling == 11
    ledger.reserve(11)  # id 11 is about to be given: a new block first
    assert ledger.ceiling == 21 and json.loads(ledger.path.read_text())["next_free_id"] == 21
    # A second run (after a crash: nothing written at exit) starts above every id the first gave.
    assert IdLedger.in_dir(tmp_path, "rig0", block=10).first_id() == 21
    assert IdLedger.in_dir(tmp_path, "rig1", block=10).first_id() == 1  # one ledger per rig


def test_unreadable_or_foreign_ledgers_are_refused_with_the_file_named(tmp_path):
    path = tmp_path / "tracker-ids-rig0.json"
    path.write_text("{not json")
    with pytest.raises(ConfigError, match="tracker-ids-rig0.json is unreadable"):
        IdLedger(path, "rig0")
    path.write_text(json.dumps({"version": 1, "rig_id": "rig7", "next_free_id": 5}))
    with pytest.raises(ConfigError, match="not a version 1 ledger of rig 'rig0'"):
        IdLedger(path, "rig0")
    path.write_text(json.dumps({"version": 1, "rig_id": "rig0", "next_free_id": 0}))
    with pytest.raises(ConfigError, match="not a version 1 ledger"):
        IdLedger(path, "rig0")


def test_a_ledger_that_cannot_be_written_is_a_config_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where the state directory should be
    with pytest.raises(ConfigError, match="state_dir: cannot write the track id ledger"):
        IdLedger.in_dir(blocker, "rig0").first_id()


def test_the_service_refuses_to_start_on_a_bad_ledger_with_status_2(tmp_path):
    (tmp_path / "tracker-ids-rig0.json").write_text("garbage")
    env = {**os.environ, "SWARMTRACK_TRACKER_STATE_DIR": str(tmp_path)}
    result = subprocess.run([sys.executable, "-m", "swarmtrack_tracker"], env=env, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert "tracker: track id ledger" in result.stderr and "unreadable" in result.stderr
    assert "Traceback" not in result.stderr
