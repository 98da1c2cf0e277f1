"""How well the classical detector's score tells drones from the background, per background type.

Renders members of the scenario family (swarmtrack_eval.family), runs the classical detector's
candidate stage (``ClassicalBackend.blobs``: boxes, contrasts, background levels, area terms) on
both views of every third frame, and scores the candidates (``classical.blob_scores``) with each
``score_weber_contrast`` range given ("none": absolute contrast alone). Per background type it
prints:

- drones >= 0.7: the share of drones at least 80 % visible with a box >= 0.7 (the tracker's score
  to start a track; a box belongs to a drone when its centre lies in the drone's silhouette box);
- off-drone >= 0.6: boxes on no drone scoring >= 0.6 (the tracker's first stage), out of all of them.

    .venv/bin/python benchmarks/classical_scores.py --members 2:1 2:4 4:0 --ranges none 0.2,0.5 0.3,0.55

Tune on family seeds 2-4, report on others (seed 1 is the evaluation's reporting split).
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from family_frames import member_frames, parse_members  # benchmarks/family_frames.py


def candidates(members: list[tuple[int, int]], frames: int, step: int) -> list[dict]:
    """One record per view and sampled frame: background type, candidates, visible drones."""
    from swarmtrack_detector.backends import create_backend

    detector = create_backend({"type": "classical"})
    records = []
    for doc, frame in member_frames(members, frames, step):
        for image, boxes, visible in ((frame.left, frame.boxes_left, frame.visible_left),
                                      (frame.right, frame.boxes_right, frame.visible_right)):
            blob_boxes, contrast, behind, area_term = detector.blobs(image)
            on_screen = np.all(np.isfinite(boxes), axis=1)
            truth = boxes[on_screen]
            cx, cy = (blob_boxes[:, 0] + blob_boxes[:, 2]) / 2, (blob_boxes[:, 1] + blob_boxes[:, 3]) / 2
            inside = ((truth[:, None, 0] <= cx) & (cx <= truth[:, None, 2])
                      & (truth[:, None, 1] <= cy) & (cy <= truth[:, None, 3]))  # (drones, candidates)
            records.append({"background": doc["background"]["type"], "contrast": contrast,
                            "behind": behind, "area_term": area_term, "inside": inside,
                            "whole": visible[on_screen] >= 0.8})
    return records


def table(records: list[dict], ranges: list[tuple[float, float] | None], absolute: float = 100.0) -> str:
    from swarmtrack_detector.backends import ClassicalConfig
    from swarmtrack_detector.backends.classical import blob_scores

    lines = ["| background | score_weber_contrast | views | drones >= 0.7 | off-drone >= 0.6 |",
             "|---|---|---|---|---|"]
    by_background: dict[str, list[dict]] = defaultdict(list)
    for record in records:
        by_background[record["background"]].append(record)
    for background, group in sorted(by_background.items()):
        for weber_range in ranges:
            config = ClassicalConfig(score_weber_contrast=weber_range,
                                     full_score_contrast=absolute if weber_range is None else None)
            found = seen = off = off_high = 0
            for r in group:
                scores = blob_scores(r["contrast"], r["behind"], r["area_term"], config)
                found += int((r["inside"][r["whole"]] & (scores[None, :] >= 0.7)).any(axis=1).sum())
                seen += int(r["whole"].sum())
                off_drone = ~r["inside"].any(axis=0)
                off += int(off_drone.sum())
                off_high += int((off_drone & (scores >= 0.6)).sum())
            lines.append(f"| {background} | {weber_range} | {len(group)} | {found / max(seen, 1):.3f} "
                         f"({seen}) | {off_high} / {off} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", nargs="+", required=True, help="FAMILY_SEED:INDEX or FAMILY_SEED:FIRST-LAST")
    parser.add_argument("--ranges", nargs="+", default=["none", "0.3,0.55"],
                        help="ZERO,FULL Weber contrasts, or none")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--step", type=int, default=3, help="every n-th frame")
    args = parser.parse_args()
    members = parse_members(args.members)
    ranges = [None if r == "none" else tuple(float(v) for v in r.split(",")) for r in args.ranges]
    print(table(candidates(members, args.frames, args.step), ranges))


if __name__ == "__main__":
    main()
