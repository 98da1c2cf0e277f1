"""``swarmtrack register``: a rig's pose in the world from the tracks it shares with a reference rig.

    swarmtrack register --reference rigA --rig-file rigB.json [--rig rigB] [--out rigB.registered.json] \\
        (--api http://127.0.0.1:8000 [--start T] [--end T] [--window-s 10] | --tracks FILE [FILE ...])

Run both rigs over the same few seconds of drones flying (curved paths, not all on one line);
the rig to register publishes positions in the frame of the pose its rig file holds (the
identity, or a guess). The tracks come from the API's history (GET /api/v1/history, each rig's
confirmed states; by default the last ``--window-s`` seconds before both rigs' latest tracks; the
key, if the API wants one, from $SWARMTRACK_API_KEY) or from files: recordings of ``swarmtrack
record --topics tracks`` (``.mcap``), or JSON Lines of TracksMsg (each line one message as on
the bus) or of history states (``/api/v1/history/export?format=jsonl``); every file may hold
either rig or both. Only confirmed, measured states count (a predicted position is the filter's
guess).

The rig file is written again to ``--out`` with its pose composed with the fit
(``registration.registered_rig``); the residual, the pairs used and the rig's clock offset
against the reference's (``Registration.clock_offset_s``) are printed. Exit status 0
when registered, 1 when the tracks do not determine the pose (too few common tracks, a
degenerate layout: the message says which), 2 when the input cannot be read.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from swarmtrack_shared import schemas
from swarmtrack_shared.rig import StereoRig

from .registration import RegistrationSettings, register, registered_rig, tracks_from_samples

Sample = tuple[str, int, float, tuple[float, float, float]]  # (rig id, track id, capture time, position)
HISTORY_PAGE = 10_000  # the API's largest page
API_KEY_ENV = "SWARMTRACK_API_KEY"


class InputError(Exception):
    """Tracks, a rig file or an API answer that cannot be read (exit status 2)."""


def _measured(status: str, predicted: bool) -> bool:
    return status == "confirmed" and not predicted


def message_samples(message: schemas.TracksMsg) -> Iterator[Sample]:
    for track in message.tracks:
        if _measured(track.status, track.predicted):
            yield message.rig_id, track.id, message.capture_time_s, track.position


def state_sample(state: dict) -> Sample | None:
    """A history state (TrackStatePublic's fields) -> its sample, None when not a measured confirmed one."""
    if not _measured(state["status"], bool(state["predicted"])):
        return None
    return str(state["rig_id"]), int(state["track_id"]), float(state["t"]), tuple(float(v) for v in state["position"])


def _line_samples(obj: dict) -> Iterator[Sample]:
    if "tracks" in obj:
        yield from message_samples(schemas.TracksMsg.model_validate(obj))
    elif "track_id" in obj:
        sample = state_sample(obj)
        if sample is not None:
            yield sample
    else:
        raise ValueError("neither a TracksMsg nor a history state")


def file_samples(path: Path) -> Iterator[Sample]:
    """Every measured confirmed sample of a recording (.mcap) or a JSON Lines file."""
    if path.suffix == ".mcap":
        # The recording format lives with the recorder, in the CLI package that runs this command.
        from swarmtrack_cli.mcap_io import RecordingError, RecordingReader

        try:
            for recorded in RecordingReader(path).messages(["tracks"]):
                yield from message_samples(schemas.decode(schemas.TracksMsg, recorded.payload, recorded.attachment))
        except (RecordingError, schemas.DecodeError) as exc:
            raise InputError(str(exc)) from None
        return
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            yield from _line_samples(json.loads(line))
        except (ValueError, KeyError, TypeError) as exc:  # ValidationError and JSONDecodeError are ValueErrors
            raise InputError(f"{path}:{number}: not a TracksMsg or history state: {exc}") from None


# ---- the API ---------------------------------------------------------------------------------------
def _get_json(url: str, timeout_s: float) -> dict:
    request = urllib.request.Request(url, headers={"Accept": "application/json"})
    if os.environ.get(API_KEY_ENV):
        request.add_header("X-API-Key", os.environ[API_KEY_ENV])
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            return json.loads(response.read())
    except urllib.error.HTTPError as exc:
        try:
            detail = json.loads(exc.read()).get("detail", "")
        except ValueError:
            detail = ""
        raise InputError(f"GET {url}: HTTP {exc.code} {exc.reason}{': ' + str(detail) if detail else ''}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise InputError(f"GET {url}: {getattr(exc, 'reason', exc)}") from None
    except ValueError as exc:
        raise InputError(f"GET {url}: not JSON: {exc}") from None


def latest_capture_time(api: str, rigs: Iterable[str], timeout_s: float) -> float:
    """The capture time of the older of the rigs' latest frames with tracks (GET /api/v1/tracks)."""
    rigs = tuple(rigs)
    query = urllib.parse.urlencode([("rig", rig) for rig in rigs] + [("class", "all")])
    current = _get_json(f"{api}/api/v1/tracks?{query}", timeout_s)["data"]
    latest = {rig: max((t["updated_at"] for t in current if t["rig_id"] == rig), default=None) for rig in rigs}
    missing = [rig for rig, t in latest.items() if t is None]
    if missing:
        raise InputError(f"the API at {api} has no current tracks of {', '.join(missing)} (rig stale or unknown): "
                         "pass --start and --end (capture times) of a stretch both rigs saw")
    return min(latest.values())


def history_samples(api: str, rig: str, start: float, end: float, timeout_s: float, max_states: int) -> Iterator[Sample]:
    """Every confirmed state of ``rig`` from ``start`` to ``end`` (capture times) in the API's history,
    page by page; InputError beyond ``max_states`` (a window too long for a registration)."""
    params = {"rig": rig, "start": start, "end": end, "status": "confirmed", "class": "all", "limit": HISTORY_PAGE}
    cursor, read = None, 0
    while True:
        query = urllib.parse.urlencode({**params, **({"cursor": cursor} if cursor else {})})
        page = _get_json(f"{api}/api/v1/history?{query}", timeout_s)
        read += len(page["data"])
        if read > max_states:
            raise InputError(f"rig {rig} has more than {max_states} states from {start} to {end} s in the API's "
                             "history: pass a shorter --window-s or --start/--end")
        for state in page["data"]:
            sample = state_sample(state)
            if sample is not None:
                yield sample
        cursor = page["next"]
        if cursor is None:
            return


# ---- the command -----------------------------------------------------------------------------------
def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="swarmtrack register", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference", required=True, help="rig id whose positions are the world's")
    parser.add_argument("--rig-file", required=True, type=Path, help="the rig to register (JSON/YAML StereoRig)")
    parser.add_argument("--rig", default=None, help="its rig id on the bus (default: the rig file's)")
    parser.add_argument("--out", type=Path, default=None, help="registered rig file (default: <rig-file>.registered.json)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--api", default=None, help="base URL of a running API, e.g. http://127.0.0.1:8000")
    source.add_argument("--tracks", nargs="+", type=Path, default=None,
                        help="recordings (.mcap) or JSON Lines of TracksMsg or history states, holding both rigs")
    parser.add_argument("--start", type=float, default=None, help="first capture time to use, s")
    parser.add_argument("--end", type=float, default=None, help="last capture time to use, s")
    parser.add_argument("--window-s", type=float, default=10.0,
                        help="--api without --start: this many seconds before --end (default: both rigs' latest)")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="per API request")
    parser.add_argument("--max-states", type=int, default=500_000, help="most history states read per rig")
    defaults = RegistrationSettings()
    parser.add_argument("--gate-m", type=float, default=defaults.gate_m,
                        help="a track is paired with the reference's nearest within this mean distance")
    parser.add_argument("--min-tracks", type=int, default=defaults.min_tracks, help="fewest common tracks")
    parser.add_argument("--min-duration-s", type=float, default=defaults.min_duration_s,
                        help="tracks covering less common time are ignored")
    parser.add_argument("--max-gap-s", type=float, default=defaults.max_gap_s,
                        help="longest gap between a track's samples bridged by interpolation")
    return parser.parse_args(argv)


def _samples(args: argparse.Namespace) -> Iterator[Sample]:
    if args.api is None:
        for path in args.tracks:
            yield from file_samples(path)
        return
    api = args.api.rstrip("/")
    try:
        end = args.end if args.end is not None else latest_capture_time(api, (args.reference, args.rig), args.timeout_s)
        start = args.start if args.start is not None else end - args.window_s
        for rig in (args.reference, args.rig):
            yield from history_samples(api, rig, start, end, args.timeout_s, args.max_states)
    except (KeyError, TypeError) as exc:  # an answer without the fields of TracksPublic / HistoryPage
        raise InputError(f"the API at {api} answered without the expected field {exc}: is it a swarmtrack API?") from None


def _rig_tracks(args: argparse.Namespace) -> tuple[dict, dict]:
    """(reference tracks, rig tracks) within --start/--end."""
    by_rig: dict[str, list] = {args.reference: [], args.rig: []}
    for rig, track_id, t, position in _samples(args):
        if rig in by_rig and (args.start is None or t >= args.start) and (args.end is None or t <= args.end):
            by_rig[rig].append((track_id, t, position))
    where = f"the API at {args.api}" if args.api else ", ".join(map(str, args.tracks))
    for rig, samples in by_rig.items():
        if not samples:
            raise InputError(f"no confirmed track states of rig {rig} in {where}")
    return tracks_from_samples(by_rig[args.reference]), tracks_from_samples(by_rig[args.rig])


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        rig = StereoRig.from_file(args.rig_file)
    except (OSError, ValueError) as exc:  # ValidationError is a ValueError
        print(f"swarmtrack register: cannot read the rig file {args.rig_file}: {exc}", file=sys.stderr)
        return 2
    args.rig = args.rig or rig.rig_id
    if args.rig != rig.rig_id:
        print(f"swarmtrack register: {args.rig_file} describes rig {rig.rig_id}, not {args.rig}", file=sys.stderr)
        return 2
    if args.rig == args.reference:
        print(f"swarmtrack register: the rig and the reference are both {args.rig}", file=sys.stderr)
        return 2
    try:
        settings = RegistrationSettings(gate_m=args.gate_m, min_tracks=args.min_tracks,
                                        min_duration_s=args.min_duration_s, max_gap_s=args.max_gap_s)
        reference_tracks, rig_tracks = _rig_tracks(args)
    except (InputError, ValueError) as exc:
        print(f"swarmtrack register: {exc}", file=sys.stderr)
        return 2
    try:
        registration = register(reference_tracks, rig_tracks, settings)
    except ValueError as exc:
        print(f"swarmtrack register: cannot register {args.rig} onto {args.reference}: {exc}", file=sys.stderr)
        return 1
    registered = registered_rig(rig, registration)
    out = args.out or args.rig_file.with_suffix(".registered.json")
    registered.to_file(out)
    pairs = " ".join(f"{a}:{b}" for a, b in registration.track_pairs)
    moved = float(np.linalg.norm(registered.t_world_from_left - rig.t_world_from_left))
    print(f"registered {args.rig} onto {args.reference}: RMS residual {registration.rms_residual_m:.4f} m over "
          f"{registration.point_pairs} point pairs of {len(registration.track_pairs)} track pairs "
          f"({args.reference}:{args.rig} ids {pairs})")
    print(f"{args.rig}'s pose turned {registration.rotation_deg:.2f} deg "
          f"and moved {moved:.3f} m from {args.rig_file}'s; written to {out}")
    offset = registration.clock_offset_s
    if offset is None:
        print(f"{args.rig}'s clock: the drones moved too little to tell it from {args.reference}'s")
    else:
        # The same sign and words as the fusion's report (it measures and corrects at run time).
        print(f"{args.rig}'s clock: {offset * 1e3:+.0f} ms off {args.reference}'s (positive: {args.rig}'s "
              "stamps are late); the fit took it out")
    return 0


if __name__ == "__main__":
    sys.exit(main())
