"""Simulated stereo rig: a quadcopter swarm in a volume, rendered for both views with ground truth.

Usage::

    from swarmtrack_camera.sim import Simulator, load_scenario
    scenario = load_scenario("paper_10")  # a bundled name, or a path to a YAML file
    sim = Simulator(scenario, scenario.build_rig())
    frame = sim.step()  # SimFrame: left/right images, ids, positions, boxes, visible fractions
"""

from .scenario import BUNDLED_SCENARIOS, Scenario, ScenarioError, load_scenario, resolve_scenario
from .simulator import SimFrame, Simulator

__all__ = ["BUNDLED_SCENARIOS", "Scenario", "ScenarioError", "SimFrame", "Simulator", "load_scenario", "resolve_scenario"]
