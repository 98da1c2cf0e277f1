"""Pipeline start: the camera is started only once the triangulator and the tracker are
subscribed (their stage tokens), over a real in-process router."""

import threading
import time

import pytest

from swarmtrack_eval.pipeline import Pipeline
from swarmtrack_shared import keys
from swarmtrack_shared.testing import client_session, local_router


def test_the_wait_for_stages_returns_once_both_tokens_are_declared(tmp_path):
    pipeline = Pipeline("tracking_10", tmp_path, max_frames=1)
    with local_router() as endpoint, client_session(endpoint) as watcher, client_session(endpoint) as stages:
        tokens = []

        def declare_late() -> None:
            time.sleep(0.5)
            tokens.append(stages.liveliness().declare_token(keys.stage_alive("rig0", "triangulator", "t-1")))
            time.sleep(0.5)
            tokens.append(stages.liveliness().declare_token(keys.stage_alive("rig0", "tracker", "k-1")))

        thread = threading.Thread(target=declare_late)
        started = time.monotonic()
        thread.start()
        pipeline._wait_for_stages(watcher, {"triangulator", "tracker"}, timeout_s=20.0)
        waited = time.monotonic() - started
        thread.join()
        assert len(tokens) == 2 and waited >= 1.0  # not before the second token
        for token in tokens:
            token.undeclare()


def test_a_stage_that_never_subscribes_is_named(tmp_path):
    pipeline = Pipeline("tracking_10", tmp_path, max_frames=1)
    with local_router() as endpoint, client_session(endpoint) as watcher, client_session(endpoint) as stages:
        token = stages.liveliness().declare_token(keys.stage_alive("rig0", "triangulator", "t-1"))
        other_rig = stages.liveliness().declare_token(keys.stage_alive("rig1", "tracker", "k-1"))
        with pytest.raises(RuntimeError, match=r"\['tracker', 'triangulator'\] not all subscribed after 2s"):
            pipeline._wait_for_stages(watcher, {"triangulator", "tracker"}, timeout_s=2.0)
        token.undeclare()
        other_rig.undeclare()
