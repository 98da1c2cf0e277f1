"""What the recording commands (``recording``) and the viewer commands (``viewers``) share: how
they stop, how they reach the bus and how a command's failure becomes exit status 2."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Callable

import zenoh

from swarmtrack_shared.bus import BusSettings, open_session
from swarmtrack_shared.service import stop_on_signals

from .mcap_io import RecordingError


def stop_event() -> threading.Event:
    """Set on Ctrl-C or SIGTERM; signals can only be caught in the main thread, so elsewhere (a
    test calling ``main``) a plain event that nothing sets."""
    if threading.current_thread() is threading.main_thread():
        return stop_on_signals()
    return threading.Event()


def client_session(router: str, shm_pool_bytes: int | None = None) -> zenoh.Session:
    """A client session to the router at ``router`` (``shm_pool_bytes``: its shared-memory pool,
    None: zenoh's). Close it when done."""
    return open_session(BusSettings(mode="client", connect=[router], shm_pool_bytes=shm_pool_bytes))


def run_command(parser: argparse.ArgumentParser, args: argparse.Namespace,
                commands: dict[str, Callable[[argparse.Namespace], int]], log_name: str) -> int:
    """Run ``args.command``: its exit status, or 2 (the reason on stderr) on a bad file or setting."""
    logging.basicConfig(level="INFO", format=f"%(asctime)s %(levelname)s {log_name}: %(message)s")
    try:
        return commands[args.command](args)
    except (RecordingError, ValueError) as exc:
        print(f"{parser.prog} {args.command}: {exc}", file=sys.stderr)
        return 2
