"""A second look at each detection: a small crop classifier that says what a box holds.

The detector's one pass over the whole frame proposes boxes; a distant airplane or a gliding bird
there is a few pixels of the same dark shape as a drone. The verifier looks again at each proposed
box, in a window around it (the object with some sky or ground), scaled to a few dozen pixels, and
answers one of background / drone / bird / airplane / helicopter. Its answer replaces the box's
class and scales its score (``score = proposal * p(class | an object) ** score_power *
p(an object) ** object_power``; with ``object_power`` unset, ``proposal * p(class) ** score_power``),
so a confident drone
stays a confident drone, an airplane the proposer took for one is an airplane, and no score rises
above the proposer's (the tracker's thresholds keep their meaning).
It costs what the boxes need (a few milliseconds for a hundred crops), not what the pixels do.

The crop (:func:`crop_windows`) is this module's, and the training (swarmtrack_train.verifier)
uses it too, so the classifier sees in service exactly what it learnt from.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

BACKGROUND = "background"


class VerifierManifest(BaseModel):
    """The ``verifier`` entry of a detector's manifest: the classifier's file and how to feed it."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    file: str  # beside the detector's model
    # Its outputs, in order; "background" (nothing worth a box) among them.
    class_names: list[str]
    crop_px: int = Field(32, gt=0, le=256)  # the side the window is scaled to
    # The window's side: this many times the box's longer side, at least min_window_px.
    context: float = Field(2.5, ge=1.0, le=8.0)
    min_window_px: int = Field(24, ge=1)
    # score = proposal * p(class | an object) ** score_power * p(an object) ** object_power,
    # p(an object) = 1 - p(background). 0 keeps the proposer's scores (the verifier then only names
    # the class), larger values trust the verifier more. object_power None is score_power, which
    # is proposal * p(class) ** score_power; a smaller one leaves more of the object-or-sky question
    # to the proposer, which looked at the whole frame, and the what-kind question to the verifier.
    score_power: float = Field(1.0, ge=0.0, le=4.0)
    object_power: float | None = Field(None, ge=0.0, le=4.0)
    # Only the best-scoring proposals of an image are looked at again; the rest are dropped.
    max_crops: int = Field(100, gt=0)
    # Boxes the proposer scored below this are published as it scored them, unverified: they feed
    # only the tracker's low-score stage, and a scene's clutter is most of its boxes.
    min_score: float = Field(0.0, ge=0.0, le=1.0)


def crop_windows(image: np.ndarray, boxes: np.ndarray, crop_px: int, context: float,
                 min_window_px: int) -> np.ndarray:
    """(H, W, 3) uint8 image, (N, 4) xyxy boxes -> (N, crop_px, crop_px, 3) uint8 windows.

    Each window is square, centred on its box, ``context`` times the box's longer side (at least
    ``min_window_px``), edge pixels repeated where it runs off the image. A window up to twice
    ``crop_px`` is resized bilinearly; a larger one bilinearly to twice ``crop_px`` and then by
    area averaging of 2 x 2 (a large helicopter scaled down without aliasing: OpenCV's INTER_AREA
    at an arbitrary ratio took 66 us a window here, these two steps 28, bilinear alone 10).
    """
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    out = np.zeros((boxes.shape[0], crop_px, crop_px, 3), dtype=np.uint8)
    height, width = image.shape[:2]
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    sides = np.maximum(context * np.max(boxes[:, 2:] - boxes[:, :2], axis=1), min_window_px)
    for k, ((cx, cy), side) in enumerate(zip(centres, sides)):
        x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
        x1, y1 = x0 + int(round(side)), y0 + int(round(side))
        window = image[max(y0, 0):min(y1, height), max(x0, 0):min(x1, width)]
        if window.size == 0:  # a box wholly off the image (cannot come from a detector)
            continue
        if x0 < 0 or y0 < 0 or x1 > width or y1 > height:  # most windows lie inside: no copy for them
            window = cv2.copyMakeBorder(window, max(-y0, 0), max(y1 - height, 0), max(-x0, 0),
                                        max(x1 - width, 0), cv2.BORDER_REPLICATE)
        if window.shape[0] > 2 * crop_px:
            window = cv2.resize(window, (2 * crop_px, 2 * crop_px), interpolation=cv2.INTER_LINEAR)
            out[k] = cv2.resize(window, (crop_px, crop_px), interpolation=cv2.INTER_AREA)
        else:
            out[k] = cv2.resize(window, (crop_px, crop_px), interpolation=cv2.INTER_LINEAR)
    return out


def box_size_features(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) xyxy -> (N, 2) float32: log2 of the box's width and height in pixels (the window
    is rescaled, so how big the object is comes in beside it)."""
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    return np.log2(np.maximum(boxes[:, 2:] - boxes[:, :2], 1.0)).astype(np.float32)


def to_verifier_input(windows_bgr: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8 BGR -> (N, 3, S, S) float32 RGB / 255, as the detector feeds its model."""
    return np.ascontiguousarray(windows_bgr[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32) / 255.0


def verified_scores(proposal: np.ndarray, probability: np.ndarray, power: float,
                    object_probability: np.ndarray | None = None, object_power: float | None = None) -> np.ndarray:
    """``proposal * probability ** power`` of two (N,) arrays in [0, 1]: never above the proposal.

    With ``object_probability`` (p(an object), N,) and an ``object_power``, ``probability`` is
    p(class) and the score is ``proposal * (p(class) / p(an object)) ** power * p(an object) **
    object_power``: the two questions weighed apart (equal powers give the one-power score)."""
    if object_power is None or object_probability is None or object_power == power:
        return (proposal * np.power(probability, power)).astype(np.float32)
    is_object = np.maximum(object_probability, 1e-12)
    given_object = np.minimum(probability / is_object, 1.0)
    return (proposal * np.power(given_object, power) * np.power(is_object, object_power)).astype(np.float32)


class CropVerifier:
    """The verifier of a manifest, run by ONNX Runtime: ``verify(image, rows) -> rows``."""

    def __init__(self, manifest: VerifierManifest, model_dir: Path, bus_class_ids: dict[str, int],
                 threads: int = 1) -> None:
        import onnxruntime as ort

        self.manifest = manifest
        path = model_dir / manifest.file
        if not path.is_file():
            raise FileNotFoundError(f"the manifest's verifier {manifest.file!r} is not at {path}")
        if BACKGROUND not in manifest.class_names:
            raise ValueError(f"a verifier's class_names must include {BACKGROUND!r}: {manifest.class_names}")
        objects = [name for name in manifest.class_names if name != BACKGROUND]
        unknown = [name for name in objects if name not in bus_class_ids]
        if unknown:
            raise ValueError(f"the verifier's classes {unknown} are not the bus's ({sorted(bus_class_ids)})")
        self._object_columns = np.array([manifest.class_names.index(name) for name in objects])
        self._object_bus_ids = np.array([bus_class_ids[name] for name in objects], dtype=np.float32)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self._session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self._inputs = [i.name for i in self._session.get_inputs()]
        self.path = path

    def probabilities(self, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) boxes of ``image`` -> (N, len(class_names)) class probabilities."""
        m = self.manifest
        windows = crop_windows(image, boxes, m.crop_px, m.context, m.min_window_px)
        feeds = dict(zip(self._inputs, (to_verifier_input(windows), box_size_features(boxes))))
        return self._session.run(None, feeds)[0]

    def verify(self, image: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(K, 6) detections, score-sorted -> the same boxes with the verifier's class and the
        scaled score, re-sorted. Only the best ``max_crops`` are kept, and of those the ones
        scoring at least ``min_score`` looked at; the others keep the proposer's class and score."""
        rows = rows[: self.manifest.max_crops]
        looked_at = rows[:, 4] >= self.manifest.min_score
        probabilities = self.probabilities(image, rows[looked_at, :4]) if looked_at.any() else None
        return self.combine(rows, looked_at, probabilities, self.manifest.score_power, self.manifest.object_power)

    def combine(self, rows: np.ndarray, looked_at: np.ndarray, probabilities: np.ndarray | None,
                score_power: float, object_power: float | None = None) -> np.ndarray:
        """Rows (K, 6), which of them were looked at (K,) and the probabilities of those -> the
        verdict on those, the others as they were, all re-sorted by score."""
        if probabilities is None:
            return rows.copy()
        merged = np.concatenate([self.verdict(rows[looked_at], probabilities, score_power, object_power),
                                 rows[~looked_at]])
        return merged[np.argsort(-merged[:, 4], kind="stable")]

    def verdict(self, rows: np.ndarray, probabilities: np.ndarray, score_power: float,
                object_power: float | None = None) -> np.ndarray:
        """Rows (K, 6) and their (K, len(class_names)) probabilities -> rows with the likeliest
        object class (bus ids) and the score scaled by its probability, in the same order."""
        rows = rows.copy()
        objects = probabilities[:, self._object_columns]  # (K, objects): background left out
        best = np.argmax(objects, axis=1)
        rows[:, 4] = verified_scores(rows[:, 4], objects[np.arange(rows.shape[0]), best], score_power,
                                     objects.sum(axis=1), object_power)
        rows[:, 5] = self._object_bus_ids[best]
        return rows  # combine sorts them with the rows not looked at
