"""Every code block of README.md, the docs site's pages (docs/) and training/README.md a user would paste runs here and
its output is checked, or its marker names the test that runs it, or says why none does (issue 15).

The blocks run as written, in a sandbox folder standing in for the repo root (its ``.venv`` and
``../shared`` are links, what they write stays there), with only what a shared test machine
needs replaced: the documented addresses (API 127.0.0.1:8000, router tcp/127.0.0.1:7447) by free
loopback ports, and a long run by a bounded one, as each test says. The live system is `make demo`'s
own command, started once for the module. A new block needs a marker (``docblocks``), or
test_every_block_is_run_or_says_why_not fails.
"""

from __future__ import annotations

import argparse
import contextlib
import http.server
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import httpx
import numpy as np
import pytest
import yaml
from docblocks import REPO, Block, all_blocks, blocks_of, marker_problems
from swarmtrack_shared.testing import client_session, free_port, pid_alive, rig_replies

from swarmtrack_camera.sources.config import LiveStereoConfig, load_source_config

THIS = str(Path(__file__).resolve().relative_to(REPO))
SHARED = REPO.parent / "shared"
OPENCV_STEREO = SHARED / "data" / "opencv-stereo"
HALMSTAD = SHARED / "data" / "halmstad-drone"


def blocks_for(request: pytest.FixtureRequest) -> list[Block]:
    """The blocks whose marker names the calling test (run by it, or checked by it though not run)."""
    me = f"{THIS}::{request.node.originalname}"
    found = [block for block in all_blocks() if block.marker and me in block.marker]
    assert found, f"no block's doc-example marker names {me}"
    return found


def commands(block: Block) -> list[list[str]]:
    """The block's command lines as argv lists (comments dropped, backslash continuations joined)."""
    text = block.text.replace("\\\n", " ")
    return [argv for line in text.splitlines() if (argv := shlex.split(line, comments=True))]


def sandbox_in(root: Path) -> Path:
    """A working folder where ``.venv/bin/...`` and ``../shared/data/...`` resolve as in a checkout."""
    cwd = root / "repo"
    cwd.mkdir()
    (cwd / ".venv").symlink_to(Path(sys.executable).parent.parent)
    (root / "shared").symlink_to(SHARED)
    return cwd


@pytest.fixture
def sandbox(tmp_path) -> Path:
    return sandbox_in(tmp_path)


def bash(script: str, cwd: Path, timeout_s: float = 120) -> subprocess.CompletedProcess:
    out = subprocess.run(["bash", "-e", "-o", "pipefail", "-c", script], cwd=cwd, capture_output=True, text=True,
                         timeout=timeout_s)
    assert out.returncode == 0, f"{script}\nexited {out.returncode}:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out


class Live(NamedTuple):
    api: str  # host:port of the API
    router: str  # the router's endpoint
    command: str  # the command run, as `make -n demo` prints it
    announced: str  # the line it printed once the API answered


def localise(text: str, api: str, router: str) -> str:
    """The documented default addresses replaced by the test's free ports."""
    text = text.replace("127.0.0.1:8000", api)
    return re.sub(r"\bswarmtrack (up|record|replay)\b", lambda m: f"swarmtrack {m[1]} --router {router}"
                  + (f" --api-port {api.rsplit(':', 1)[1]}" if m[1] == "up" else ""), text)


def read_until(log: Path, pattern: str, timeout_s: float, process: subprocess.Popen) -> str:
    """The first line of ``log`` matching ``pattern``, waiting for it while the process runs."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        match = re.search(f"^.*{pattern}.*$", log.read_text(errors="replace"), re.MULTILINE)
        if match:
            return match[0]
        assert process.poll() is None, f"exited {process.returncode} before printing {pattern!r}:\n" \
                                       f"{log.read_text(errors='replace')[-4000:]}"
        time.sleep(0.25)
    raise AssertionError(f"{pattern!r} not printed in {timeout_s} s:\n{log.read_text(errors='replace')[-4000:]}")


def stop_launcher(process: subprocess.Popen, state_dir: Path) -> None:
    """SIGTERM to the launcher by its PID (it stops its children, as on Ctrl-C); then SIGKILL to
    any child it left behind, by the PIDs it wrote. Before a launcher exists, the group this test
    started (bash and what it runs) is killed."""

    def state() -> dict | None:
        try:
            return json.loads((state_dir / "launcher.json").read_text())
        except (OSError, ValueError):
            return None

    started = state()
    if started is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    elif pid_alive(started["launcher"]):
        os.kill(started["launcher"], signal.SIGTERM)
    try:
        process.wait(30)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(10)
    for child in (state() or {}).get("children", {}).values():  # read again: restarts change PIDs
        if child["pid"] and pid_alive(child["pid"]):
            os.kill(child["pid"], signal.SIGKILL)


@contextlib.contextmanager
def running(script: str, cwd: Path, log: Path) -> Iterator[subprocess.Popen]:
    """``script`` in bash in the background (it runs ``swarmtrack up``), stopped as Ctrl-C would at the end."""
    with log.open("w") as out:
        process = subprocess.Popen(["bash", "-e", "-c", script], cwd=cwd, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    try:
        yield process
    finally:
        stop_launcher(process, cwd / "swarmtrack-state")


def make_dry_run(target: str) -> list[str]:
    """The commands ``make TARGET`` would run (``make -n``: printed, not run)."""
    out = subprocess.run(["make", "-n", "--no-print-directory", target], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


# ---- the documents' markers ------------------------------------------------------------------------
def test_every_block_is_run_or_says_why_not():
    blocks = all_blocks()
    assert {block.document for block in blocks} >= {"README.md", "docs/index.md", "docs/api.md", "docs/cameras.md",
                                                    "docs/evaluation.md", "training/README.md"}
    problems = [problem for block in blocks for problem in marker_problems(block)]
    assert not problems, "\n".join(problems)


def test_the_marker_check_finds_unmarked_blocks_and_missing_tests():
    text = ("```bash\nmake demo\n```\n\n<!-- doc-example: run by tests/docs/test_doc_examples.py::test_nothing -->\n"
            "```python\nprint(1)\n```\n\n<!-- doc-example: not run: a diagram -->\n\n    indented code\n\n"
            f"<!-- doc-example: run by {THIS}::test_every_block_is_run_or_says_why_not (a note) -->\n```\nx\n```\n")
    blocks = blocks_of(text, "x.md")
    assert [(b.line, b.info, b.text) for b in blocks] == [(1, "bash", "make demo\n"), (6, "python", "print(1)\n"),
                                                          (12, "", "indented code\n"), (15, "", "x\n")]
    problems = [marker_problems(block) for block in blocks]
    assert "no '<!-- doc-example" in problems[0][0]
    assert problems[1] == ["x.md:6: its marker names tests/docs/test_doc_examples.py::test_nothing, "
                           "which does not exist"]
    assert problems[2:] == [[], []] and blocks[3].run_by == f"{THIS}::test_every_block_is_run_or_says_why_not"


# ---- Configuration, Deployment -----------------------------------------------------------------------
def test_settings_error_message(sandbox, request):
    """The console example: its command prints exactly the lines the block shows."""
    (block,) = blocks_for(request)
    lines = block.text.splitlines()
    command = [line.removeprefix("$ ") for line in lines if line.startswith("$ ")]
    expected = [line for line in lines if not line.startswith("$ ")]
    out = subprocess.run(["bash", "-c", "\n".join(command)], cwd=sandbox, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2  # a configuration error, so `swarmtrack up` stops everything
    assert (out.stdout + out.stderr).splitlines() == expected


def test_compose_example_names_what_compose_has(request):
    """Not run (no Docker engine on CI): the key it makes is one, and the service it scales and the
    variable it sets exist in docker-compose.yml (tests/test_deploy.py checks each service's recipe
    and environment)."""
    (block,) = blocks_for(request)
    line = re.fullmatch(r"(?P<vars>(?:[A-Z_]+=(?:\$\([^)]*\)|\S+) )+)docker compose up (?P<args>.*)\n", block.text)
    assert line, block.text
    for name, value in re.findall(r"([A-Z_]+)=(\$\([^)]*\)|\S+)", line["vars"]):
        assert re.fullmatch(r"[0-9a-f]{32}\n", bash(f"echo {value}", REPO).stdout), value
        assert f"${{{name}" in (REPO / "docker-compose.yml").read_text(), f"compose does not use {name}"
    scaled = re.findall(r"--scale ([\w-]+)=\d+", line["args"])
    services = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    assert scaled and all(name in services for name in scaled), (scaled, sorted(services))


# ---- docs/evaluation.md ------------------------------------------------------------------------------
class Parsed(Exception):
    """Raised instead of running: the command line parsed."""


def test_evaluation_runs_parse(monkeypatch, capsys, request):
    """Not run (each takes minutes to hours): every `run` line parses with the evaluation's own
    parser, so no option has been renamed or dropped."""
    from swarmtrack_eval import cli

    parse = argparse.ArgumentParser.parse_args

    def parse_only(self, args=None, namespace=None):
        raise Parsed(parse(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_only)
    (block,) = blocks_for(request)
    runs = commands(block)
    assert runs
    for argv in runs:
        assert argv[:4] == [".venv/bin/python", "-m", "swarmtrack_eval", "run"], argv
        try:
            cli.main(argv[3:])
        except Parsed as parsed:
            assert parsed.args[0].command == "run"
        except SystemExit:
            pytest.fail(f"{shlex.join(argv)}: {capsys.readouterr().err}")


def test_evaluation_report_and_checks(sandbox, request):
    """`report` rebuilds, from the committed results.json, exactly the committed tables (the
    results.md docs/evaluation.md links to) and CSV; the two `--check` commands find the committed
    files current."""
    (block,) = blocks_for(request)
    (sandbox / "results").mkdir()
    (sandbox / "results/results.json").write_bytes((REPO / "results/results.json").read_bytes())
    out = bash(block.text, sandbox).stdout
    assert re.search(r"wrote results/results.json, results.csv, results.md and (\d+) plots\n", out), out[-2000:]
    for name in ("results/results.md", "results/results.csv"):
        assert (sandbox / name).read_text() == (REPO / name).read_text(), f"{name} differs from the committed one"
    plots = {path.name for path in (sandbox / "results").glob("*.png")}
    assert plots and plots == {path.name for path in (REPO / "results").glob("*.png")}
    assert "scenario files are current" in out and re.search(r"\d+ tables are current", out)


# ---- Real cameras and recorded data: monocular footage -----------------------------------------------
@pytest.mark.timeout(300)
def test_monocular_footage(sandbox, request):
    """The command scores V_DRONE_007 against its labels and writes the annotated video and the report."""
    if not (HALMSTAD / "V_DRONE_007.mp4").is_file():
        pytest.skip(f"Halmstad videos not found at {HALMSTAD} (../shared/data/halmstad-drone)")
    (block,) = blocks_for(request)
    out = bash(block.text, sandbox, timeout_s=280).stdout
    report = json.loads((sandbox / "report.json").read_text())
    video = cv2.VideoCapture(str(sandbox / "annotated.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == report["frames"] == report["labelled_frames"] > 250
    video.release()
    assert f"V_DRONE_007.mp4: {report['frames']} frames" in out
    # docs/cameras.md quotes these settings' coverage: a confirmed track on 97.4 % of the labelled drone.
    assert report["tracks"]["coverage"] > 0.95 and report["detection"]["iou=0.3"]["recall"] > 0.9


# ---- Real cameras: from a chessboard to live 3D tracks ---------------------------------------------
@contextlib.contextmanager
def mjpeg_cameras(left: list[bytes], right: list[bytes], fps: float = 10.0) -> Iterator[tuple[str, str]]:
    """Two HTTP MJPEG cameras on loopback (URLs of the left and right), showing frame i of both at the
    same moment, as a synchronised pair of IP cameras would."""
    stop, start = threading.Event(), time.monotonic()

    class Camera(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            frames = {"/left.mjpg": left, "/right.mjpg": right}.get(self.path)
            if frames is None:
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
            self.end_headers()
            index = int((time.monotonic() - start) * fps)
            with contextlib.suppress(OSError):  # the camera service hung up
                while not stop.wait(max(0.0, start + index / fps - time.monotonic())):
                    jpeg = frames[index % len(frames)]
                    self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n%s\r\n"
                                     % (len(jpeg), jpeg))
                    index += 1

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Camera)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, name="mjpeg", daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        yield f"{base}/left.mjpg", f"{base}/right.mjpg"
    finally:
        stop.set()
        server.shutdown()
        server.server_close()


@pytest.mark.integration
@pytest.mark.timeout(240)
def test_chessboard_calibration_and_live_cameras(sandbox, request):
    """The three steps on OpenCV's 13 chessboard pairs, saved as calib/*.png; the two cameras are
    MJPEG streams on loopback (an HTTP URL, one of the kinds `left:` takes) showing those pairs.
    Calibration, the source file and the rig file reach the running system: the camera serves the
    calibrated rig on the bus and the API shows the detector's preview of the rectified left frame."""
    if not OPENCV_STEREO.is_dir():
        pytest.skip(f"OpenCV stereo sample data not found at {OPENCV_STEREO} (../shared/data/opencv-stereo)")
    (block,) = blocks_for(request)
    (sandbox / "calib").mkdir()
    jpegs: dict[str, list[bytes]] = {"left": [], "right": []}
    for side in jpegs:
        for path in sorted(OPENCV_STEREO.glob(f"{side}[0-9][0-9].jpg")):
            cv2.imwrite(str(sandbox / "calib" / f"{path.stem}.png"), cv2.imread(str(path)))
            jpegs[side].append(path.read_bytes())
    api, router = f"127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    with mjpeg_cameras(jpegs["left"], jpegs["right"]) as (left_url, right_url):
        script = localise(block.text, api, router)
        script, n_left = re.subn(r"^left: 0 ", f"left: {left_url} ", script, flags=re.MULTILINE)
        script, n_right = re.subn(r"^right: 1$", f"right: {right_url}", script, flags=re.MULTILINE)
        assert n_left == n_right == 1, "the block's source no longer names devices 0 and 1"
        log = sandbox / "steps.log"
        with running(script, sandbox, log) as process:
            calibrated = read_until(log, r"used \d+ pairs", 60, process)
            assert "used 13 pairs" in calibrated and float(re.search(r"stereo ([\d.]+) px", calibrated)[1]) < 0.5
            read_until(log, f"swarmtrack is up: API at http://{api}", 120, process)
            source = load_source_config(sandbox / "cameras.yaml")
            assert isinstance(source, LiveStereoConfig) and source.calibration == Path("rig.yaml")
            rig = json.loads((sandbox / "rig.rig.json").read_text())
            with client_session(router) as session:
                (served,) = rig_replies(session, rig["rig_id"], timeout_s=60)
            assert served.model_dump(mode="json") == rig
            deadline = time.monotonic() + 90
            while (preview := httpx.get(f"http://{api}/api/v1/rigs/{rig['rig_id']}/preview.jpg", timeout=5)).is_error:
                assert time.monotonic() < deadline, f"no preview of {rig['rig_id']}:\n{log.read_text()[-4000:]}"
                time.sleep(0.5)
            image = cv2.imdecode(np.frombuffer(preview.content, np.uint8), cv2.IMREAD_COLOR)
            assert image is not None and image.shape[1] * 3 == image.shape[0] * 4  # 640x480, maybe scaled


# ---- the live system: `make demo`'s command -----------------------------------------------------------
@pytest.fixture(scope="module")
def live(tmp_path_factory) -> Iterator[Live]:
    """`make demo`'s command (as `make -n demo` prints it) on free loopback ports, in a sandbox, once
    the API serves confirmed tracks; stopped as Ctrl-C would when the module ends."""
    command = make_dry_run("demo")[-1]
    cwd = sandbox_in(tmp_path_factory.mktemp("live"))
    api, router = f"127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    log = cwd / "up.log"
    with running(localise(command, api, router), cwd, log) as process:
        announced = read_until(log, "swarmtrack is up", 120, process)
        deadline = time.monotonic() + 90
        while httpx.get(f"http://{api}/api/v1/tracks?status=confirmed", timeout=5).json()["count"] == 0:
            assert time.monotonic() < deadline, f"no confirmed track in 90 s:\n{log.read_text()[-4000:]}"
            time.sleep(0.5)
        yield Live(api, router, command, announced)


@pytest.mark.integration
def test_two_commands(live, request):
    """`make demo` runs `swarmtrack up` (here on free ports), which prints the API's address; `make
    test` runs pytest (only printed by `make -n`: it is the suite this test belongs to). The README and
    the docs site's getting-started page show the same two commands."""
    blocks = blocks_for(request)
    assert {block.document for block in blocks} == {"README.md", "docs/index.md"}
    assert all(commands(block) == [["make", "demo"], ["make", "test"]] for block in blocks)
    assert live.command == ".venv/bin/swarmtrack up"
    assert f"http://{live.api}" in live.announced
    assert re.search(r"\S*python -m pytest\b", make_dry_run("test")[-1])


@pytest.mark.integration
def test_current_tracks(live, tmp_path, request):
    """The curl line prints the current tracks as JSON; the dashboard and docs addresses it names answer."""
    (block,) = blocks_for(request)
    out = bash(localise(block.text, live.api, live.router), tmp_path).stdout
    tracks = json.loads(out)
    assert tracks["count"] == len(tracks["data"]) > 0
    assert all(t["rig_id"] == "rig0" and len(t["position"]) == 3 for t in tracks["data"])
    urls = re.findall(r"http://\S+", "".join(line for line in block.text.splitlines(True) if line.startswith("#")))
    assert len(urls) == 2
    for url in urls:
        response = httpx.get(localise(url, live.api, live.router), timeout=10)
        assert response.status_code == 200 and response.headers["content-type"].startswith("text/html"), url


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_record_replay_info(live, tmp_path, request):
    """Recording 4 s instead of 30: every topic asked for is recorded, `info` lists the same counts
    and the Foxglove views, and `replay` publishes them all again, its frames to the live detector."""
    (block,) = blocks_for(request)
    script, bounded = re.subn(r"--duration 30\b", "--duration 4", localise(block.text, live.api, live.router))
    assert bounded == 1
    cwd = sandbox_in(tmp_path)
    out = bash(script, cwd, timeout_s=150).stdout
    recorded = dict(re.findall(r"(\w+) (\d+)", re.search(r"^recorded (.*?) message\(s\)", out, re.M)[1]))
    topics = re.search(r"--topics (\S+)", block.text)[1].split(",")
    assert sorted(recorded) == sorted(topics) and all(int(n) > 0 for n in recorded.values()), recorded
    listed: dict[str, int] = {}  # frames come on one key per detector worker: summed per topic
    for n, key in re.findall(r"^\s+(\d+)\s+\w+\s+(swarmtrack/v1/data/rig0/\S+)", out, re.M):
        listed[key.split("/")[4]] = listed.get(key.split("/")[4], 0) + int(n)
    assert listed == {topic: int(n) for topic, n in recorded.items()}, out
    assert "views (Foxglove):" in out and "foxglove.SceneUpdate" in out
    replayed_line = re.search(r"^replayed (.*?) message\(s\) in [\d.]+s(.*)$", out, re.M)
    assert dict(re.findall(r"(\w+) (\d+)", replayed_line[1])) == recorded
    dropped = re.search(r"(\d+) frame\(s\) with no live detector", replayed_line[2])
    assert dropped is None or int(dropped[1]) < int(recorded["frames"]), replayed_line[0]
