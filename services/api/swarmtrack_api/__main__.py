"""``python -m swarmtrack_api``: serve the API with uvicorn on settings.host:settings.port.

uvicorn turns SIGTERM and Ctrl-C into a graceful shutdown, which runs the app's lifespan exit:
the zenoh session closes and the history writer flushes before the process ends.
"""

from __future__ import annotations

import sys

import uvicorn
from swarmtrack_shared.service import default_instance_id, setup_logging
from swarmtrack_shared.settings import ConfigError, build_settings

from .app import create_app
from .settings import ApiSettings


def main() -> int:
    try:
        settings = build_settings(ApiSettings)
    except ConfigError as exc:
        print(f"swarmtrack-api: {exc}", file=sys.stderr)
        return 2
    log = setup_logging("api", default_instance_id("api"))
    log.info("serving on http://%s:%d (docs at /docs)", settings.host, settings.port)
    # log_config=None: uvicorn's loggers go through the service's log format.
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_config=None,
                lifespan="on", timeout_graceful_shutdown=5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
