"""Stereo calibration CLI: chessboard pairs in, rig file (OpenCV YAML) and StereoRig JSON out.

    python -m swarmtrack_camera.calibrate --board 9x6 --square-size 0.025 \\
        --image-list stereo_calib.xml --out rig.yaml
    python -m swarmtrack_camera.calibrate --board 9x6 --square-size 0.025 \\
        --left 'calib/left*.png' --right 'calib/right*.png' --out rig.yaml
    python -m swarmtrack_camera.calibrate --board 9x6 --square-size 0.025 \\
        --source live.json --max-pairs 25 --min-interval-s 1.0 --out rig.yaml

``--source`` takes a frame-source config (JSON/YAML, see swarmtrack_camera.sources) such as two
live cameras or two videos, and keeps pairs where the board is found in both images, at least
``--min-interval-s`` apart (move the board between them).

Writes ``--out`` (FileStorage YAML, see swarmtrack_camera.calibration) and the rectified pair's
StereoRig as JSON (``--rig-out``, default: the output path with ``.rig.json``). The rig's pose is
that of the physical left camera in the world (``--rotation`` 9 numbers row by row,
``--position`` x y z), identity / origin by default. The square size sets the unit of the
baseline: give it in metres.
Exit status 0 on success, 2 when the calibration fails (the message names the rejected pairs).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from swarmtrack_camera.calibration import (
    CalibrationError,
    ChessboardSpec,
    PairDetection,
    StereoCalibration,
    calibrate_from_detections,
    detect_pair,
    image_pairs_from_globs,
    image_pairs_from_list,
    read_image_pairs,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m swarmtrack_camera.calibrate", description="Stereo chessboard calibration."
    )
    parser.add_argument("--board", required=True, help="inner corners, columns x rows, e.g. 9x6")
    parser.add_argument("--square-size", type=float, required=True, help="square side (metres for a rig in metres)")
    inputs = parser.add_mutually_exclusive_group(required=True)
    inputs.add_argument("--image-list", type=Path, help="OpenCV image list XML/YAML (left, right, left, ...)")
    inputs.add_argument("--left", help="glob of left images (use with --right)")
    inputs.add_argument("--source", type=Path, help="frame-source config (JSON/YAML) to capture pairs from")
    parser.add_argument("--right", help="glob of right images (use with --left)")
    parser.add_argument("--max-pairs", type=int, default=30, help="with --source: pairs to collect")
    parser.add_argument("--min-interval-s", type=float, default=1.0, help="with --source: time between kept pairs")
    parser.add_argument("--out", type=Path, required=True, help="rig file to write (.yaml)")
    parser.add_argument("--rig-out", type=Path, help="StereoRig JSON to write (default: <out>.rig.json)")
    parser.add_argument("--rig-id", default="rig0")
    parser.add_argument("--rotation", type=float, nargs=9, metavar="R",
                        help="world-from-left-camera rotation, row-major (default identity)")
    parser.add_argument("--position", type=float, nargs=3, metavar=("X", "Y", "Z"), default=(0.0, 0.0, 0.0),
                        help="left camera position in the world (default origin)")
    parser.add_argument("--max-pair-rms", type=float, default=2.0, help="drop pairs above this error (px)")
    parser.add_argument("--alpha", type=float, default=0.0, help="rectification scaling: 0 crop, 1 keep all")
    return parser


def detections_from_source(config_path: Path, board: ChessboardSpec, max_pairs: int, min_interval_s: float):
    """Pairs from a live/video source where the board is found in both images."""
    from swarmtrack_camera.sources import load_source_config, open_source

    detections: list[PairDetection] = []
    last_kept_t = -np.inf
    with open_source(load_source_config(config_path)) as source:
        for pair in source:
            if len(detections) >= max_pairs:
                break
            if pair.t_capture_s - last_kept_t < min_interval_s:
                continue
            detection = detect_pair(f"pair{pair.seq:05d}", pair.left, pair.right, board)
            if detection.problem is None:
                detections.append(detection)
                last_kept_t = pair.t_capture_s
                print(f"kept {detection.name} ({len(detections)}/{max_pairs})", file=sys.stderr)
    return detections


def run(args: argparse.Namespace) -> StereoCalibration:
    board = ChessboardSpec.parse(args.board, args.square_size)
    if args.source is not None:
        detections = detections_from_source(args.source, board, args.max_pairs, args.min_interval_s)
    else:
        if args.image_list is not None:
            paths = image_pairs_from_list(args.image_list)
        elif args.right is None:
            raise CalibrationError("--left needs --right")
        else:
            paths = image_pairs_from_globs(args.left, args.right)
        detections = [detect_pair(name, left, right, board) for name, left, right in read_image_pairs(paths)]
    calibration = calibrate_from_detections(detections, board, args.max_pair_rms, args.alpha)
    calibration.save(args.out)
    rotation = np.eye(3) if args.rotation is None else np.asarray(args.rotation).reshape(3, 3)
    rig = calibration.rectified_rig(rotation, args.position, rig_id=args.rig_id)
    rig_out = args.rig_out or args.out.with_suffix(".rig.json")
    rig.to_file(rig_out)
    return calibration


def main(argv: list[str] | None = None) -> int:
    from swarmtrack_camera.sources import SourceError

    args = build_parser().parse_args(argv)
    try:
        calibration = run(args)
    except (CalibrationError, SourceError, ValueError) as exc:
        print(f"calibration failed: {exc}", file=sys.stderr)
        return 2
    print(f"used {len(calibration.used_pairs)} pairs; RMS left {calibration.rms_left_px:.3f} px, "
          f"right {calibration.rms_right_px:.3f} px, stereo {calibration.rms_stereo_px:.3f} px; "
          f"baseline {calibration.baseline:.4g} (square-size units)")
    for rejected in calibration.rejected_pairs:
        print(f"rejected {rejected.name}: {rejected.reason}")
    print(f"wrote {args.out} and {args.rig_out or args.out.with_suffix('.rig.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
