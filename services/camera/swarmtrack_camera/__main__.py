"""``python -m swarmtrack_camera``: run the simulated stereo rig (settings from SWARMTRACK_CAMERA_*)."""

import sys

from swarmtrack_shared.service import run_service

from .service import CameraService, prepare
from .settings import CameraSettings

if __name__ == "__main__":
    sys.exit(run_service("camera", CameraSettings, CameraService, prepare))
