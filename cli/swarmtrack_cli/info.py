"""``swarmtrack info run.mcap``: what a recording holds, one line per channel (key)."""

from __future__ import annotations

from pathlib import Path

from .mcap_io import RECORDING_METADATA, RecordingReader


def describe(path: str | Path) -> str:
    """The summary ``info`` prints: messages, span, rig, start, served rigs, then each channel."""
    reader = RecordingReader(path)
    meta = reader.metadata.get(RECORDING_METADATA, {})
    lines = [f"{reader.path}: {reader.message_count} message(s) over {reader.duration_s:.2f}s, "
             f"rig {meta.get('rig', '?')}, started {meta.get('started_at', '?')}, rigs served: "
             f"{', '.join(reader.rigs) or 'none'}"]
    lines.extend(f"  {channel.messages:8d}  {channel.kind:<10s} {channel.key}"
                 f"{'' if channel.role == 'data' else f' ({channel.role})'}" for channel in reader.channels)
    if reader.views:
        lines.append("  views (Foxglove):")
        lines.extend(f"  {view.messages:8d}  {view.kind:<28s} {view.key}" for view in reader.views)
    return "\n".join(lines)
