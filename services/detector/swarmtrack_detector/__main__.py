"""``python -m swarmtrack_detector``: run one detector worker (settings from SWARMTRACK_DETECTOR_*)."""

import sys

from swarmtrack_shared.service import run_service

from .service import DetectorService, prepare
from .settings import DetectorSettings

if __name__ == "__main__":
    sys.exit(run_service("detector", DetectorSettings, DetectorService, prepare))
