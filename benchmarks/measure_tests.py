"""The figures some tests measure (recovery, several hosts), collected into one results file.

    .venv/bin/python benchmarks/measure_tests.py tests/integration/test_recovery.py \
        --out results/recovery.json [--runs 1] --expect recovery

Runs pytest on the given tests ``--runs`` times, each time with ``SWARMTRACK_MEASURE_OUT`` set to
a fresh folder, where each test that passes writes its figures as ``<name>.json``
(tests/integration/test_recovery.py, tests/hosts/test_hosts.py). The tests assert what the
documents state besides the figures (ids kept, nothing lost or duplicated), so only runs that
pass count: a failed run, or one that wrote no ``--expect`` file (a skipped test), stops it and
writes nothing. OUT gets what ran and every run's figures; ``python -m swarmtrack_eval
doctables`` renders the recovery and hosts tables of docs/deployment.md from it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import provenance  # benchmarks/provenance.py


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tests", nargs="+", help="pytest paths")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--expect", nargs="+", required=True, metavar="NAME",
                        help="measurement files every run must write (<NAME>.json)")
    parser.add_argument("--runs", type=int, default=1)
    args = parser.parse_args()
    ran = provenance.start()
    runs = []
    for i in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="swarmtrack-measure-") as out:
            cmd = [sys.executable, "-m", "pytest", *args.tests, "-x", "-q", "-s", "-p", "no:cacheprovider"]
            print(f"run {i + 1} of {args.runs}: {' '.join(cmd[2:])}", flush=True)
            rc = subprocess.run(cmd, cwd=provenance.REPO, env={**os.environ, "SWARMTRACK_MEASURE_OUT": out}).returncode
            figures = {p.stem: json.loads(p.read_text()) for p in sorted(Path(out).glob("*.json"))}
        missing = [name for name in args.expect if name not in figures]
        if rc != 0 or missing:
            print(f"run {i + 1}: pytest exited {rc}" + (f", no figures for {', '.join(missing)} (skipped?)"
                                                        if missing else "") + f"; {args.out} not written",
                  file=sys.stderr)
            return 1
        runs.append(figures)
    provenance.write_json(args.out, {"what_ran": ran.finish(tests=args.tests, runs=args.runs, pinning="none"),
                                     "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
