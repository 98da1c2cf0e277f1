"""A client generated from the running service's /openapi.json by a maintained generator
(openapi-python-client) builds, imports and reads current tracks and history from that service:
the contract is usable by client generators, not only valid (issue 15)."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from swarmtrack_shared.bus import wait_for

pytestmark = pytest.mark.timeout(180)
GENERATOR = Path(sys.executable).with_name("openapi-python-client")


def test_generated_client_reads_tracks_and_history(api_settings, publisher, serve, feed_tracks, tmp_path,
                                                   monkeypatch):
    with serve(api_settings()) as base, feed_tracks(publisher, tracks=3):
        assert wait_for(lambda: httpx.get(f"{base}/api/v1/tracks").json()["count"] == 3, 20.0)
        document = tmp_path / "openapi.json"
        document.write_text(httpx.get(f"{base}/openapi.json").text)
        out = tmp_path / "client"
        # The generator knows binary bodies as application/octet-stream only; the JPEG preview is one.
        config = tmp_path / "generator.yaml"
        config.write_text("content_type_overrides:\n  image/jpeg: application/octet-stream\n")
        generated = subprocess.run(
            [str(GENERATOR), "generate", "--path", str(document), "--output-path", str(out), "--meta", "none",
             "--config", str(config), "--fail-on-warning"], capture_output=True, text=True, timeout=150,
            # the generator formats its output with ruff, which lives beside it in the venv
            env={**os.environ, "PATH": f"{GENERATOR.parent}{os.pathsep}{os.environ.get('PATH', '')}"})
        assert generated.returncode == 0, generated.stdout + generated.stderr
        assert wait_for(lambda: httpx.get(f"{base}/api/v1/history", params={"limit": 5}).json()["count"] > 0, 20.0)

        # --meta none writes the package itself into the output folder.
        monkeypatch.syspath_prepend(str(out.parent))
        package = importlib.import_module(out.name)
        client = package.Client(base_url=base, timeout=httpx.Timeout(10.0))
        api_modules = {p.stem: p for p in (out / "api").rglob("*.py") if p.stem != "__init__"}
        tracks_module = importlib.import_module(_module_of(out, api_modules, "list_tracks"))
        history_module = importlib.import_module(_module_of(out, api_modules, "history"))

        tracks = tracks_module.sync(client=client)
        assert tracks.count == 3 and len(tracks.data) == 3
        assert {t.status for t in tracks.data} == {"confirmed"}
        assert all(len(t.position) == 3 for t in tracks.data)

        started = time.time()
        history = history_module.sync(client=client, limit=10)
        assert 0 < history.count <= 10 and len(history.data) == history.count
        assert all(row.rig_id == "rig0" for row in history.data) and time.time() - started < 10


def _module_of(out: Path, modules: dict[str, Path], wanted: str) -> str:
    """The generated module for an operation: its file is named after the operation id."""
    matches = sorted(name for name in modules if name.startswith(wanted) or name.endswith(wanted))
    assert matches, f"no generated module like {wanted!r} among {sorted(modules)}"
    relative = modules[matches[0]].relative_to(out.parent).with_suffix("")
    return ".".join(relative.parts)
