"""``python -m swarmtrack_tracker`` (settings from SWARMTRACK_TRACKER_*)."""

import sys

from swarmtrack_shared.service import run_service

from .service import TrackerService
from .settings import TrackerSettings

if __name__ == "__main__":
    sys.exit(run_service("tracker", TrackerSettings, TrackerService))
