"""``python -m swarmtrack_fusion`` (settings from SWARMTRACK_FUSION_*)."""

import sys

from swarmtrack_shared.service import run_service

from .service import FusionService
from .settings import FusionSettings

if __name__ == "__main__":
    sys.exit(run_service("fusion", FusionSettings, FusionService))
