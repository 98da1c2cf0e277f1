"""Track ids that are never reused, even across tracker restarts (the history is keyed by them).

A ledger file per rig holds a ceiling: every id below it may have been handed out. A tracker
starts at the ceiling and, before it gives out an id at or above the ceiling, raises it by a
block (one small atomic write per ``block`` births, none per frame). A crash between writes
therefore skips at most a block of ids, and never reuses one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from swarmtrack_shared.settings import ConfigError

LEDGER_VERSION = 1


class IdLedger:
    def __init__(self, path: Path, rig_id: str, block: int = 1000) -> None:
        if block < 1:
            raise ValueError("block must be >= 1")
        self.path, self.rig_id, self.block = Path(path), rig_id, block
        self.ceiling = self._read()

    @classmethod
    def in_dir(cls, state_dir: Path, rig_id: str, block: int = 1000) -> "IdLedger":
        return cls(Path(state_dir) / f"tracker-ids-{rig_id}.json", rig_id, block)

    def first_id(self) -> int:
        """The first id of a new run: the ceiling, above every id an earlier run may have given out."""
        first = self.ceiling
        try:
            self.reserve(first)
        except OSError as exc:
            raise ConfigError(f"state_dir: cannot write the track id ledger {self.path}: {exc}") from exc
        return first

    def reserve(self, next_id: int) -> None:
        """Call with the tracker's next id after every update; writes only when it reaches the ceiling."""
        if next_id >= self.ceiling:
            self._write(next_id + self.block)

    def _read(self) -> int:
        if not self.path.exists():
            return 1
        try:
            state = json.loads(self.path.read_text())
            version, rig, ceiling = state["version"], state["rig_id"], state["next_free_id"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"track id ledger {self.path} is unreadable ({exc}); restore it or move it away "
                             "(ids would otherwise be reused)") from exc
        if version != LEDGER_VERSION or rig != self.rig_id or not isinstance(ceiling, int) or ceiling < 1:
            raise ConfigError(f"track id ledger {self.path} is not a version {LEDGER_VERSION} ledger of rig "
                             f"{self.rig_id!r}: {state}")
        return ceiling

    def _write(self, ceiling: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w") as f:
            json.dump({"version": LEDGER_VERSION, "rig_id": self.rig_id, "next_free_id": ceiling}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)  # atomic: a crash leaves the old ledger or the new one
        self.ceiling = ceiling
