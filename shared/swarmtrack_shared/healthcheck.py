"""``python -m swarmtrack_shared.healthcheck FILE [MAX_AGE_S]``: exit 0 if FILE was touched recently."""

import os
import sys
import time


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python -m swarmtrack_shared.healthcheck FILE [MAX_AGE_S]", file=sys.stderr)
        return 2
    max_age = float(argv[1]) if len(argv) > 1 else 10.0
    try:
        age = time.time() - os.stat(argv[0]).st_mtime
    except FileNotFoundError:
        print(f"unhealthy: {argv[0]} does not exist", file=sys.stderr)
        return 1
    if age > max_age:
        print(f"unhealthy: last heartbeat {age:.1f}s ago", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
