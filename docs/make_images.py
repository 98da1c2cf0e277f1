"""The README's two pictures, from a real run: `swarmtrack up` on the simulated rig (the demo's
default scenario, paper_10), the dashboard as Debian's Chromium shows it, and a 3D plot of the
confirmed tracks' last seconds as the API's history holds them.

    .venv/bin/python docs/make_images.py          # writes docs/images/dashboard.png, tracks-3d.png

Everything stays on loopback (free ports, a temporary folder for the history and state); the
launcher is stopped as Ctrl-C would stop it. Takes about a minute, more on a loaded machine.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from swarmtrack_shared.testing import free_port

REPO = Path(__file__).resolve().parents[1]
IMAGES = REPO / "docs" / "images"
SWARMTRACK = Path(sys.executable).parent / "swarmtrack"
# As tests/api/test_api_dashboard.py launches it: no GPU, no network beyond loopback.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def wait_for(predicate, timeout_s: float, what: str, process: subprocess.Popen, log: Path):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"swarmtrack up exited {process.returncode} before {what}:\n{log.read_text()[-3000:]}")
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    raise SystemExit(f"no {what} within {timeout_s:.0f} s:\n{log.read_text()[-3000:]}")


def confirmed(api: str) -> int:
    try:
        return httpx.get(f"{api}/api/v1/tracks?status=confirmed", timeout=5).json()["count"]
    except httpx.HTTPError:
        return 0


def screenshot_dashboard(api: str, out: Path) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1360, "height": 1000}, device_scale_factor=1)
            page.goto(api + "/")
            # Drawn views, the camera preview and the services' rows: the page has had a few updates.
            page.wait_for_function("() => Number(document.querySelector('#view-top').dataset.count) > 0",
                                   timeout=60_000)
            page.wait_for_function("() => document.querySelector('#preview-img').naturalWidth > 0", timeout=60_000)
            page.wait_for_function("() => document.querySelectorAll('#services-table tbody tr').length >= 4",
                                   timeout=60_000)
            time.sleep(3.0)  # trails grow
            page.screenshot(path=str(out), full_page=True)
        finally:
            browser.close()


def confirmed_history(api: str, seconds: float) -> dict[int, list[tuple[float, list[float]]]]:
    """track id -> [(capture time, position)] of the last ``seconds`` of confirmed states."""
    latest = httpx.get(f"{api}/api/v1/tracks?status=confirmed", timeout=5).json()["data"]
    end = max(t["last_seen_s"] for t in latest)
    paths: dict[int, list[tuple[float, list[float]]]] = {}
    params: dict = {"start": end - seconds, "end": end, "status": "confirmed", "limit": 10_000}
    while True:
        page = httpx.get(f"{api}/api/v1/history", params=params, timeout=30).json()
        for state in page["data"]:
            paths.setdefault(state["track_id"], []).append((state["t"], state["position"]))
        if not page["next"]:
            return paths
        params["cursor"] = page["next"]


def plot_tracks(paths: dict[int, list[tuple[float, list[float]]]], seconds: float, out: Path, caption: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure = plt.figure(figsize=(8, 7), dpi=100)
    axes = figure.add_subplot(projection="3d")
    colours = plt.get_cmap("tab10")
    for i, (track_id, states) in enumerate(sorted(paths.items())):
        xyz = list(zip(*(position for _, position in sorted(states))))
        colour = colours(i % 10)
        axes.plot(*xyz, color=colour, linewidth=1.5)
        axes.scatter(*(axis[-1] for axis in xyz), color=colour, s=40)
        axes.text(*(axis[-1] for axis in xyz), f" {track_id}", color=colour, fontsize=9)
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_zlabel("z (m)")
    axes.set_title(f"Confirmed tracks, their last {seconds:g} s (world frame)")
    figure.text(0.02, 0.02, caption, fontsize=7, color="0.35")
    figure.savefig(out, bbox_inches="tight")
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper_10")
    parser.add_argument("--warmup-s", type=float, default=15.0, help="run this long after the first confirmed track")
    parser.add_argument("--trail-s", type=float, default=6.0, help="seconds of each track the 3D plot draws")
    parser.add_argument("--out", type=Path, default=IMAGES)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    api, router = f"127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    command = [str(SWARMTRACK), "up", "--scenario", args.scenario, "--router", router,
               "--api-port", api.rsplit(":", 1)[1]]
    with tempfile.TemporaryDirectory(prefix="swarmtrack-images-") as folder:
        log = Path(folder) / "up.log"
        with log.open("w") as out:
            process = subprocess.Popen(command, cwd=folder, stdout=out, stderr=subprocess.STDOUT)
        try:
            wait_for(lambda: re.search("swarmtrack is up", log.read_text()), 180, "its 'is up' line", process, log)
            wait_for(lambda: confirmed(f"http://{api}") >= 8, 120, "8 confirmed tracks", process, log)
            time.sleep(args.warmup_s)
            screenshot_dashboard(f"http://{api}", args.out / "dashboard.png")
            paths = confirmed_history(f"http://{api}", args.trail_s)
        finally:
            process.send_signal(signal.SIGTERM)  # the launcher stops its children, as on Ctrl-C
            try:
                process.wait(60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)
    caption = (f"docs/make_images.py: `swarmtrack up --scenario {args.scenario}` (simulated rig), "
               f"history from /api/v1/history, {time.strftime('%Y-%m-%d')}, {os.uname().machine}")
    plot_tracks(paths, args.trail_s, args.out / "tracks-3d.png", caption)
    print(f"wrote {args.out / 'dashboard.png'} and {args.out / 'tracks-3d.png'} ({len(paths)} tracks)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
