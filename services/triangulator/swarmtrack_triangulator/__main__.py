"""``python -m swarmtrack_triangulator`` (settings from SWARMTRACK_TRIANGULATOR_*)."""

import sys

from swarmtrack_shared.service import run_service

from .service import TriangulatorService
from .settings import TriangulatorSettings

if __name__ == "__main__":
    sys.exit(run_service("triangulator", TriangulatorSettings, TriangulatorService))
