"""What a benchmark ran, for its ``--json`` file: machine, versions, date, command line, settings.

A script calls :func:`start` before it measures (the load average then says how quiet the machine
was) and :meth:`Run.finish` with its own settings (backend, model, threads, pinning ...) when it
writes. ``python -m swarmtrack_eval doctables`` prints these fields under every table it renders.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Distributions whose versions move the figures; the ones not installed are left out.
PACKAGES = ("numpy", "scipy", "onnxruntime", "onnxruntime-gpu", "opencv-python-headless", "opencv-python",
            "eclipse-zenoh", "filterpy", "numba", "fastapi")


def _rel(path: Path | str) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def command_line() -> str:
    """The command as run from the repository root: the script's path relative to it, then its arguments."""
    return shlex.join([_rel(sys.argv[0]), *sys.argv[1:]])


def cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def memory_gib() -> float | None:
    try:
        kb = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                  if line.startswith("MemTotal:"))
        return round(kb / 2**20, 1)
    except (OSError, StopIteration):
        return None


def versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def model_info(path: Path | str) -> dict:
    """A model file as a result names it: its path (relative to the repository) and sha256."""
    data = Path(path).read_bytes()
    return {"path": _rel(path), "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def onnx_model(config) -> dict | None:
    """The model file a detector backend config runs here, as model_info names it: its model_path, else the
    shipped model the ONNX backend picks for this machine's execution provider; None for another backend."""
    if getattr(config, "type", None) != "onnx":
        return None
    from swarmtrack_detector.backends.onnx import resolve_model_path

    return model_info(resolve_model_path(config))


def load_1min() -> float | None:
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None


class Run:
    def __init__(self) -> None:
        self.started, self.load_at_start = time.monotonic(), load_1min()

    def finish(self, **settings) -> dict:
        """The ``what_ran`` block: ``settings`` are the script's own (backend, model, threads, pinning ...)."""
        return {
            "command": command_line(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "duration_s": round(time.monotonic() - self.started, 1),
            "machine": {"arch": platform.machine(), "cores": os.cpu_count(), "cpu_model": cpu_model(),
                        "memory_gib": memory_gib(), "os": f"{platform.system()} {platform.release()}",
                        "load_average_1min": [self.load_at_start, load_1min()]},  # at the start, at the end
            "python": platform.python_version(),
            "versions": versions(),
            **settings,
        }


def start() -> Run:
    return Run()


def _plain(value):
    """numpy scalars (a benchmark's counts and timings) as the Python numbers json writes."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def write_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, default=_plain) + "\n")
    print(f"wrote {path}", file=sys.stderr)
