"""The bus edge the recorder and the viewer bridges stand on: subscriptions to some data topics of
one rig (or every rig), feeding one worker thread.

The subscribers' callbacks run on zenoh's receiving thread (``indirect=False``): the default hands
each subscriber's samples to a Python thread of its own, which loses the order between topics.
They only stamp and queue, under one lock so that queue order is receive order: that thread must
never wait on a disk, an encoder or a viewer (it would stall every subscriber of the session).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import zenoh

from swarmtrack_shared import keys
from swarmtrack_shared.bus import Counters, sample_bytes

from .topics import ANY_RIG, parse_topics, topic_key

# (topic, key, receive time ns, payload, attachment)
Sample = tuple[str, str, int, bytes, "bytes | None"]


class BusEdge:
    """Subscribes to ``topics`` of ``rig`` (``'*'``: every rig) at ``start()``; hands each sample
    to ``_accept`` on zenoh's thread, with ``_cond`` held, and runs ``_work`` on its own thread.

    A subclass keeps its queue: ``_accept`` queues a sample (True: wake the worker) or drops it;
    ``_work`` takes from the queue, waiting on ``_cond``, until ``_closing`` says to stop; its
    ``stop()`` calls ``_close``. Receive times are the wall clock at ``__init__`` plus monotonic
    time since, so they never go backwards within one run.
    """

    def __init__(self, session: zenoh.Session, topics: Sequence[str], rig: str, thread_name: str) -> None:
        self.topics = parse_topics(topics)
        if rig != ANY_RIG:
            keys.rig(rig)  # validates the id
        self.session, self.rig = session, rig
        self.counters = Counters()
        self._cond = threading.Condition()
        self._closing = False
        self._subscribers: list[zenoh.Subscriber] = []
        self._wall0_ns, self._mono0_ns = time.time_ns(), time.monotonic_ns()
        self._thread = threading.Thread(target=self._work, name=thread_name, daemon=True)

    def start(self):
        self._thread.start()
        for topic in self.topics:
            callback = zenoh.handlers.Callback(lambda sample, topic=topic: self._on_sample(topic, sample), indirect=False)
            self._subscribers.append(self.session.declare_subscriber(topic_key(topic, self.rig), callback))
        return self

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def stop(self):
        raise NotImplementedError

    def receive_time_ns(self) -> int:
        return self._wall0_ns + (time.monotonic_ns() - self._mono0_ns)

    def _on_sample(self, topic: str, sample: zenoh.Sample) -> None:  # zenoh's thread: stamp and queue only
        payload, attachment = sample_bytes(sample)
        with self._cond:
            if self._closing:
                return
            if self._accept((topic, str(sample.key_expr), self.receive_time_ns(), payload, attachment)):
                self._cond.notify()

    def _accept(self, sample: Sample) -> bool:
        raise NotImplementedError

    def _work(self) -> None:
        raise NotImplementedError

    def _close(self, join_timeout_s: float | None = None) -> None:
        """Undeclare the subscribers, tell the worker to stop and wait for it (what it does with
        what is still queued is the subclass's choice)."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(join_timeout_s)
