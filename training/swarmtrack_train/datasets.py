"""YOLO-format datasets: label files, folder discovery, and the augmented training-crop dataset.

YOLO layout (the Ultralytics/YOLOv6 convention): every image ``.../images/.../name.jpg`` has a label
file ``.../labels/.../name.txt`` with one line per object, ``class x_centre y_centre width height``,
all normalised to [0, 1] by the image size. A missing or empty label file means "no object".
Polygon lines (class x1 y1 x2 y2 ...) are reduced to their bounding box, as Ultralytics does.

swarmtrack adds one optional sibling folder, ``.../distractors/.../name.txt`` (same format): boxes
of known look-alikes (birds in the Halmstad videos). They are never targets; the crop sampler
centres crops on them so that hard negatives are actually seen in training.

The network is fully convolutional: it trains on small random crops of full-resolution images
(small drones keep their pixel size) and runs on whole frames at inference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml
from pydantic import BaseModel, ConfigDict, Field
from torch.utils.data import Dataset

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
PAD_VALUE = 114  # YOLO's grey for pixels outside the source image


# ---- label files ---------------------------------------------------------------------------
def xyxy_to_xywhn(boxes_xyxy: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) pixel corners -> (N, 4) normalised centre/size, clipped to the image."""
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4).copy()
    b[:, [0, 2]] = b[:, [0, 2]].clip(0, width)
    b[:, [1, 3]] = b[:, [1, 3]].clip(0, height)
    out = np.empty_like(b)
    out[:, 0] = (b[:, 0] + b[:, 2]) / 2 / width
    out[:, 1] = (b[:, 1] + b[:, 3]) / 2 / height
    out[:, 2] = (b[:, 2] - b[:, 0]) / width
    out[:, 3] = (b[:, 3] - b[:, 1]) / height
    return out


def xywhn_to_xyxy(boxes_xywhn: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) normalised centre/size -> (N, 4) pixel corners."""
    b = np.asarray(boxes_xywhn, dtype=np.float64).reshape(-1, 4)
    half_w, half_h = b[:, 2] * width / 2, b[:, 3] * height / 2
    cx, cy = b[:, 0] * width, b[:, 1] * height
    return np.stack([cx - half_w, cy - half_h, cx + half_w, cy + half_h], axis=1)


def write_yolo_labels(path: Path, classes: np.ndarray, boxes_xywhn: np.ndarray) -> None:
    """Write one label file; an empty file marks an image with no object."""
    lines = [
        f"{int(c)} {b[0]:.6f} {b[1]:.6f} {b[2]:.6f} {b[3]:.6f}"
        for c, b in zip(np.asarray(classes).reshape(-1), np.asarray(boxes_xywhn).reshape(-1, 4))
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def read_yolo_labels(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """-> (classes (N,) int64, boxes_xywhn (N, 4) float64); a missing file gives N = 0."""
    classes: list[int] = []
    boxes: list[list[float]] = []
    if path.is_file():
        for line_number, line in enumerate(path.read_text().splitlines(), start=1):
            values = line.split()
            if not values:
                continue
            if len(values) < 5 or len(values) % 2 == 0:
                raise ValueError(f"{path}:{line_number}: expected 'class xc yc w h' or a polygon")
            numbers = [float(v) for v in values[1:]]
            if len(numbers) == 4:
                boxes.append(numbers)
            else:  # polygon: x1 y1 x2 y2 ... -> its bounding box
                xs, ys = numbers[0::2], numbers[1::2]
                x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
                boxes.append([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0])
            classes.append(int(float(values[0])))
    return np.asarray(classes, dtype=np.int64), np.asarray(boxes, dtype=np.float64).reshape(-1, 4)


def sibling_path(image_path: Path, folder: str, suffix: str = ".txt") -> Path:
    """Image path -> the same name under the last ``images`` folder replaced by ``folder``."""
    parts = list(image_path.parts)
    if "images" not in parts:
        raise ValueError(f"{image_path} is not inside an 'images' folder")
    index = len(parts) - 1 - parts[::-1].index("images")
    parts[index] = folder
    return Path(*parts).with_suffix(suffix)


# ---- folders -------------------------------------------------------------------------------
def list_images(source: str | Path, split: str | None = None) -> list[Path]:
    """Image paths of a YOLO dataset.

    ``source`` may be a folder (searched recursively for images under an ``images`` folder), a
    ``.txt`` file listing image paths, or a ``data.yaml`` (with ``path`` and ``train``/``val``
    keys, each a folder, a list file or a list of those); ``split`` picks the yaml key.
    """
    source = Path(source)
    if source.suffix in (".yaml", ".yml"):
        config = yaml.safe_load(source.read_text())
        if split is None or split not in config:
            raise ValueError(f"{source}: give a split present in the yaml (have {sorted(config)})")
        root = Path(config.get("path", source.parent))
        if not root.is_absolute():
            root = source.parent / root
        entries = config[split] if isinstance(config[split], list) else [config[split]]
        return sorted(p for entry in entries for p in list_images(root / entry))
    if source.suffix == ".txt":
        base = source.parent
        lines = [line.strip() for line in source.read_text().splitlines() if line.strip()]
        return [Path(line) if Path(line).is_absolute() else base / line for line in lines]
    if not source.is_dir():
        raise FileNotFoundError(f"no dataset at {source}")
    images = sorted(
        p for p in source.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and "images" in p.parts
    )
    if not images:
        raise FileNotFoundError(f"no images under an 'images' folder in {source}")
    return images


@dataclass(frozen=True)
class LabelledImage:
    """One image of a dataset with its boxes in pixels."""

    path: Path
    width: int
    height: int
    classes: np.ndarray  # (N,) int64
    boxes_xyxy: np.ndarray  # (N, 4) float32 pixels
    distractors_xyxy: np.ndarray  # (K, 4) float32 pixels, never targets


class YoloFolder:
    """All images of one YOLO dataset with labels read once (images stay on disk)."""

    def __init__(self, source: str | Path, split: str | None = None, single_class: bool = False):
        self.source = Path(source)
        self.items: list[LabelledImage] = []
        for path in list_images(source, split):
            height, width = _image_size(path)
            classes, boxes = read_yolo_labels(sibling_path(path, "labels"))
            _, distractors = read_yolo_labels(sibling_path(path, "distractors"))
            if single_class:
                classes = np.zeros_like(classes)
            self.items.append(
                LabelledImage(
                    path=path,
                    width=width,
                    height=height,
                    classes=classes,
                    boxes_xyxy=xywhn_to_xyxy(boxes, width, height).astype(np.float32),
                    distractors_xyxy=xywhn_to_xyxy(distractors, width, height).astype(np.float32),
                )
            )

    def __len__(self) -> int:
        return len(self.items)

    def num_classes(self) -> int:
        """1 + the largest class id present (at least 1)."""
        ids = [int(item.classes.max()) for item in self.items if item.classes.size]
        return max(ids, default=0) + 1

    def load(self, index: int) -> np.ndarray:
        """(H, W, 3) BGR uint8 image."""
        image = cv2.imread(str(self.items[index].path), cv2.IMREAD_COLOR)
        if image is None:
            raise OSError(f"cannot read {self.items[index].path}")
        return image


def _image_size(path: Path) -> tuple[int, int]:
    """(height, width) without decoding the whole image where the header allows it."""
    with path.open("rb") as file:
        header = file.read(65536)
    if header[:8] == b"\x89PNG\r\n\x1a\n":
        return int.from_bytes(header[20:24], "big"), int.from_bytes(header[16:20], "big")
    if header[:2] == b"\xff\xd8":  # JPEG: walk the segments to the first start-of-frame
        offset = 2
        while offset + 9 < len(header):
            marker, length = header[offset + 1], int.from_bytes(header[offset + 2 : offset + 4], "big")
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
                return (
                    int.from_bytes(header[offset + 5 : offset + 7], "big"),
                    int.from_bytes(header[offset + 7 : offset + 9], "big"),
                )
            offset += 2 + length
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise OSError(f"cannot read {path}")
    return image.shape[0], image.shape[1]


# ---- augmentation --------------------------------------------------------------------------
class AugmentConfig(BaseModel):
    """Training-crop augmentation. Scales are applied to the source image before cropping."""

    model_config = ConfigDict(extra="forbid")

    crop_size: int = Field(320, ge=32, le=2048, multiple_of=16)
    scale_min: float = Field(0.6, gt=0)
    scale_max: float = Field(1.6, gt=0)
    # Chance that a crop is centred (with jitter) on a target, or a distractor when there is none.
    focus_probability: float = Field(0.8, ge=0, le=1)
    mosaic_probability: float = Field(0.5, ge=0, le=1)
    flip_lr_probability: float = Field(0.5, ge=0, le=1)
    hsv_gain: tuple[float, float, float] = (0.015, 0.6, 0.35)  # hue, saturation, value
    blur_probability: float = Field(0.15, ge=0, le=1)
    # A box cut by the crop border is kept while at least this fraction of it stays inside.
    min_visible_fraction: float = Field(0.4, ge=0, le=1)
    min_box_px: float = Field(2.0, ge=0)


def crop_and_scale(
    image: np.ndarray,  # (H, W, 3)
    boxes_xyxy: np.ndarray,  # (N, 4)
    out_size: int,
    scale: float,
    centre_xy: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scale the image by ``scale`` and cut an ``out_size`` square centred on ``centre_xy``.

    Returns (crop (S, S, 3), boxes (N, 4) in crop pixels, unclipped, and their scaled areas (N,)).
    """
    half = out_size / 2
    # Affine source -> crop: x' = scale * (x - cx) + half.
    matrix = np.array(
        [[scale, 0.0, half - scale * centre_xy[0]], [0.0, scale, half - scale * centre_xy[1]]],
        dtype=np.float64,
    )
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    crop = cv2.warpAffine(
        image, matrix, (out_size, out_size), flags=interpolation, borderValue=(PAD_VALUE,) * 3
    )
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4) * scale
    boxes[:, [0, 2]] += matrix[0, 2]
    boxes[:, [1, 3]] += matrix[1, 2]
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return crop, boxes, areas


def clip_boxes(
    boxes: np.ndarray, areas: np.ndarray, width: float, height: float, min_visible: float, min_px: float
) -> np.ndarray:
    """Clip (N, 4) boxes to the frame; -> bool (N,) of those still visible enough to be targets."""
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, width)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, height)
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    visible = (w * h) / np.maximum(areas, 1e-9)
    return (visible >= min_visible) & (w >= min_px) & (h >= min_px)


def augment_hsv(image: np.ndarray, gains: tuple[float, float, float], rng: np.random.Generator) -> None:
    """Random hue/saturation/value change of a BGR uint8 image, in place (YOLO's recipe)."""
    r = rng.uniform(-1, 1, 3) * np.asarray(gains) + 1
    hue, sat, val = cv2.split(cv2.cvtColor(image, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float64)
    lut_hue = ((x * r[0]) % 180).astype(np.uint8)
    lut_sat = np.clip(x * r[1], 0, 255).astype(np.uint8)
    lut_val = np.clip(x * r[2], 0, 255).astype(np.uint8)
    merged = cv2.merge((cv2.LUT(hue, lut_hue), cv2.LUT(sat, lut_sat), cv2.LUT(val, lut_val)))
    cv2.cvtColor(merged, cv2.COLOR_HSV2BGR, dst=image)


class TrainCrops(Dataset):
    """Augmented square crops sampled from one or more YOLO folders.

    ``__getitem__`` ignores its index: each call draws a source image by the folder weights, so
    an "epoch" is simply ``samples_per_epoch`` draws. Returns (image (3, S, S) uint8 RGB,
    targets (N, 5) float32 rows of class, x1, y1, x2, y2 in crop pixels).
    """

    def __init__(
        self,
        folders: list[YoloFolder],
        weights: list[float] | None = None,
        config: AugmentConfig | None = None,
        samples_per_epoch: int | None = None,
    ):
        if not folders or any(len(f) == 0 for f in folders):
            raise ValueError("need at least one non-empty folder")
        weights = [1.0] * len(folders) if weights is None else list(weights)
        if len(weights) != len(folders) or min(weights) < 0 or sum(weights) <= 0:
            raise ValueError("one non-negative weight per folder, not all zero")
        self.folders = folders
        self.folder_probabilities = np.asarray(weights, dtype=np.float64) / sum(weights)
        self.config = config or AugmentConfig()
        self.samples_per_epoch = samples_per_epoch or sum(len(f) for f in folders)

    def __len__(self) -> int:
        return self.samples_per_epoch

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        # torch seeds each worker differently; drawing the numpy seed from it keeps workers apart.
        rng = np.random.default_rng(int(torch.randint(0, 2**62, ()).item()))
        cfg = self.config
        if rng.random() < cfg.mosaic_probability:
            image, classes, boxes = self._mosaic(rng)
        else:
            image, classes, boxes = self._crop(rng, cfg.crop_size)
        if rng.random() < cfg.flip_lr_probability:
            image = image[:, ::-1]
            boxes[:, [0, 2]] = cfg.crop_size - boxes[:, [2, 0]]
        image = np.ascontiguousarray(image)
        augment_hsv(image, cfg.hsv_gain, rng)
        if rng.random() < cfg.blur_probability:
            image = cv2.GaussianBlur(image, (0, 0), sigmaX=float(rng.uniform(0.5, 1.5)))
        rgb_chw = torch.from_numpy(np.ascontiguousarray(image[:, :, ::-1].transpose(2, 0, 1)))
        targets = np.concatenate([classes[:, None], boxes], axis=1).astype(np.float32)
        return rgb_chw, torch.from_numpy(targets)

    def _draw(self, rng: np.random.Generator) -> tuple[YoloFolder, int]:
        folder = self.folders[rng.choice(len(self.folders), p=self.folder_probabilities)]
        return folder, int(rng.integers(len(folder)))

    def _crop(self, rng: np.random.Generator, out_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        folder, index = self._draw(rng)
        item = folder.items[index]
        image = folder.load(index)
        scale = math.exp(rng.uniform(math.log(cfg.scale_min), math.log(cfg.scale_max)))
        window = out_size / scale  # crop side in source pixels
        focus = item.boxes_xyxy if len(item.boxes_xyxy) else item.distractors_xyxy
        if len(focus) and rng.random() < cfg.focus_probability:
            box = focus[rng.integers(len(focus))]
            # Jitter so the object lands anywhere in the inner 80% of the crop, not always mid.
            jitter = rng.uniform(-0.4, 0.4, 2) * window
            centre = ((box[0] + box[2]) / 2 + jitter[0], (box[1] + box[3]) / 2 + jitter[1])
        else:
            centre = (
                rng.uniform(min(window / 2, item.width / 2), max(item.width - window / 2, item.width / 2)),
                rng.uniform(min(window / 2, item.height / 2), max(item.height - window / 2, item.height / 2)),
            )
        crop, boxes, areas = crop_and_scale(image, item.boxes_xyxy, out_size, scale, centre)
        keep = clip_boxes(boxes, areas, out_size, out_size, cfg.min_visible_fraction, cfg.min_box_px)
        return crop, item.classes[keep], boxes[keep]

    def _mosaic(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Four half-size crops from four random images tiled 2 x 2: more objects and backgrounds
        per sample, which is what rare positives need."""
        half = self.config.crop_size // 2
        canvas = np.empty((2 * half, 2 * half, 3), dtype=np.uint8)
        all_classes, all_boxes = [], []
        for row in range(2):
            for col in range(2):
                crop, classes, boxes = self._crop(rng, half)
                canvas[row * half : (row + 1) * half, col * half : (col + 1) * half] = crop
                boxes = boxes + np.array([col, row, col, row], dtype=np.float64) * half
                all_classes.append(classes)
                all_boxes.append(boxes)
        return canvas, np.concatenate(all_classes), np.concatenate(all_boxes).reshape(-1, 4)


def collate_crops(batch: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (images (B, 3, S, S) float 0..1 RGB, targets (T, 6): batch index, class, x1, y1, x2, y2)."""
    images = torch.stack([image for image, _ in batch]).float().div_(255.0)
    targets = [
        torch.cat([torch.full((len(t), 1), float(i)), t], dim=1) for i, (_, t) in enumerate(batch)
    ]
    return images, torch.cat(targets) if targets else torch.zeros((0, 6))


def pad_to_multiple(image: np.ndarray, multiple: int) -> np.ndarray:
    """Pad (H, W, 3) at the bottom/right with YOLO grey up to multiples of ``multiple``."""
    height, width = image.shape[:2]
    pad_h, pad_w = (-height) % multiple, (-width) % multiple
    if pad_h == 0 and pad_w == 0:
        return image
    return cv2.copyMakeBorder(image, 0, pad_h, 0, pad_w, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3)


def to_model_input(images_bgr: list[np.ndarray], multiple: int = 16) -> np.ndarray:
    """Same-size BGR uint8 frames -> (B, 3, H', W') float32 RGB 0..1, padded to ``multiple``."""
    padded = [pad_to_multiple(image, multiple) for image in images_bgr]
    batch = np.stack(padded)[..., ::-1].transpose(0, 3, 1, 2)
    return np.ascontiguousarray(batch, dtype=np.float32) / np.float32(255.0)
