"""Training checkpoints: the model's config and weights plus free-form fields (epoch, metrics, args).

Its own module so that train (which writes them), evaluate and export (which read them) all depend
on it rather than on each other.
"""

from __future__ import annotations

from pathlib import Path

import torch

from .model import DetectorConfig, DroneYolo


def save_checkpoint(path: str | Path, model: DroneYolo, extra: dict) -> None:
    torch.save({"config": model.config.model_dump(), "model": model.state_dict(), **extra}, path)


def load_checkpoint(path: str | Path) -> tuple[DroneYolo, dict]:
    """-> (model in eval mode, the checkpoint's other fields)."""
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    model = DroneYolo(DetectorConfig(**checkpoint.pop("config")))
    model.load_state_dict(checkpoint.pop("model"))
    return model.eval(), checkpoint
