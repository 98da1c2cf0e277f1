"""Installed size of the CLI's optional ``rerun`` extra (``pip install -e 'cli[rerun]'``).

Usage: .venv/bin/python benchmarks/measure_extra_size.py [--extra rerun]

Creates an empty virtual environment in a temporary folder, pip-installs the extra's requirements
as cli/pyproject.toml lists them (from the package index, with their dependencies), and prints
what they added to site-packages in MB (10^6 bytes) and MiB, and the largest distributions.
The count is for a fresh environment: where the CLI is installed already, its shared dependencies
(numpy) are there and the extra adds that much less.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import tomllib
import venv
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "cli" / "pyproject.toml"


def tree_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extra", default="rerun")
    args = parser.parse_args()
    requirements = tomllib.loads(PYPROJECT.read_text())["project"]["optional-dependencies"][args.extra]
    with tempfile.TemporaryDirectory(prefix="extra-size-") as tmp:
        venv.create(tmp, with_pip=True)
        python = Path(tmp) / "bin" / "python"
        site = Path(subprocess.check_output([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                                            text=True).strip())
        before = {p.name: tree_bytes(p) if p.is_dir() else p.stat().st_size for p in site.iterdir()}
        subprocess.run([python, "-m", "pip", "install", "-q", "--disable-pip-version-check", *requirements], check=True)
        added = {p.name: (tree_bytes(p) if p.is_dir() else p.stat().st_size) - before.get(p.name, 0)
                 for p in site.iterdir()}
    total = sum(added.values())
    print(f"cli[{args.extra}] = {', '.join(requirements)} on Python {sys.version.split()[0]}: "
          f"{total / 1e6:.0f} MB ({total / 2**20:.0f} MiB) installed in a fresh environment")
    for name, size in sorted(added.items(), key=lambda item: -item[1])[:6]:
        print(f"  {name:40s} {size / 1e6:7.1f} MB")


if __name__ == "__main__":
    main()
