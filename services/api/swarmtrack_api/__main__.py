"""``python -m swarmtrack_api``: serve the API with uvicorn on settings.host:settings.port.

uvicorn turns SIGTERM and Ctrl-C into a graceful shutdown, which runs the app's lifespan exit:
the zenoh session closes and the history writer flushes before the process ends.
"""

from __future__ import annotations

import sys

import uvicorn
from swarmtrack_shared.service import await_go, default_instance_id, setup_logging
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
    # The app and uvicorn's protocol classes, but no socket, session or history yet (create_app
    # opens nothing): a warm standby waits after this for the supervisor's go.
    # log_config=None: uvicorn's loggers go through the service's log format.
    config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port, log_config=None,
                            lifespan="on", timeout_graceful_shutdown=5)
    config.load()
    if not await_go(log):
        return 0
    log.info("serving on http://%s:%d (docs at /docs)", settings.host, settings.port)
    server = uvicorn.Server(config)
    try:
        server.run()
    except KeyboardInterrupt:  # re-raised by uvicorn after its graceful shutdown, as uvicorn.run does
        pass
    return 0 if server.started else 3  # 3: uvicorn.run's status when start-up failed (port taken)


if __name__ == "__main__":
    sys.exit(main())
