"""Sampled frames of scenario family members, for the classical detector's benchmarks."""

from __future__ import annotations

import sys
from collections.abc import Iterator


def parse_members(specs: list[str]) -> list[tuple[int, int]]:
    """'2:3' or '2:0-7' -> [(family seed, member index), ...]; warns on the reporting split."""
    members = []
    for spec in specs:
        seed, indices = spec.split(":")
        first, _, last = indices.partition("-")
        members += [(int(seed), i) for i in range(int(first), int(last or first) + 1)]
    if any(seed == 1 for seed, _ in members):
        print("warning: family seed 1 is the evaluation's reporting split: do not tune on it", file=sys.stderr)
    return members


def member_frames(members: list[tuple[int, int]], frames: int, step: int) -> Iterator[tuple[dict, object]]:
    """(member document, simulator Frame) for every step-th of the first ``frames`` frames of each member."""
    from swarmtrack_camera.sim.scenario import Scenario
    from swarmtrack_camera.sim.simulator import Simulator
    from swarmtrack_eval.family import member

    for family_seed, index in members:
        doc = member(family_seed, index)
        scenario = Scenario.model_validate(doc)
        sim = Simulator(scenario, scenario.build_rig())
        for f in range(frames):
            frame = sim.step()
            if f % step == 0:
                yield doc, frame
