"""MediaPipe Hands adapter: image in, 21 keypoints per hand out (bundled models, offline)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ihoi_core.hand_search import HandSearchConfig, needs_search, search_tiles


@dataclass(frozen=True)
class DetectorConfig:
    """MediaPipe Hands settings."""

    max_num_hands: int = 2  # hands detected per image
    model_complexity: int = 1  # 0 = lite landmark model, 1 = full
    min_detection_confidence: float = 0.5  # palm detector threshold
    static_image_mode: bool = True  # True: detect on every frame (no tracking state between frames)
    retry_padded: bool = True  # when nothing is found, retry once on the image padded to 2x size
    # The second pass on tiles for missed or small hands (hand_search.py); off by default here.
    search: HandSearchConfig = field(default_factory=HandSearchConfig)

    @classmethod
    def for_frames(cls, max_num_hands: int = 2, tracking: bool = False,
                   search_budget_ms: float = 0.0) -> 'DetectorConfig':
        """The settings for a stream of frames: with tracking, MediaPipe's video mode follows
        the hands between frames, and the padded retry (a 2x image) and the tiled search are
        off, since they would mix other coordinates into the tracking state."""
        search = replace(HandSearchConfig(), budget_ms=0.0 if tracking else search_budget_ms)
        return cls(max_num_hands=max_num_hands, static_image_mode=not tracking,
                   retry_padded=not tracking, search=search)


@dataclass
class HandDetection:
    """One hand as MediaPipe sees it, with handedness corrected for a non-mirrored camera."""

    keypoints_2d: np.ndarray  # (21, 2) pixels, MediaPipe order
    world_keypoints: np.ndarray  # (21, 3) metres, camera-aligned axes, origin near the hand centre
    handedness: str  # 'right' or 'left'
    score: float  # handedness confidence

    @property
    def box_size_px(self) -> float:
        return float((self.keypoints_2d.max(0) - self.keypoints_2d.min(0)).max())


class MediaPipeHands:
    """Runs MediaPipe Hands. Not thread-safe: use one instance per thread."""

    def __init__(self, config: DetectorConfig = DetectorConfig()):
        import mediapipe as mp  # imported here: it takes ~1 s and prints its own log lines
        self.config = config
        self._hands = mp.solutions.hands.Hands(
            static_image_mode=config.static_image_mode, max_num_hands=config.max_num_hands,
            model_complexity=config.model_complexity,
            min_detection_confidence=config.min_detection_confidence)

    def detect(self, image_rgb: np.ndarray) -> list[HandDetection]:
        """image_rgb: (H, W, 3) uint8, contiguous. Returns every hand found (may be empty)."""
        start = time.perf_counter()
        found = self._run(image_rgb)
        call_ms = (time.perf_counter() - start) * 1e3
        if not found and self.config.retry_padded:
            found = self._run_padded(image_rgb)
        h, w = image_rgb.shape[:2]
        if needs_search(found, w, h, self.config.max_num_hands, self.config.search):
            found = search_tiles(self._run, image_rgb, found, self.config.max_num_hands,
                                 self.config.search, call_ms)
        return found

    def _run_padded(self, image_rgb: np.ndarray) -> list[HandDetection]:
        # MediaPipe misses hands that fill most of the frame: shrink them by padding the image.
        h, w = image_rgb.shape[:2]
        top, left = h // 2, w // 2
        padded = np.zeros((2 * h, 2 * w, 3), np.uint8)
        padded[top:top + h, left:left + w] = image_rgb
        found = self._run(padded)
        for det in found:
            det.keypoints_2d -= np.array([left, top], np.float64)
        return found

    def _run(self, image_rgb: np.ndarray) -> list[HandDetection]:
        h, w = image_rgb.shape[:2]
        out = self._hands.process(np.ascontiguousarray(image_rgb))
        if not out.multi_hand_landmarks:
            return []
        detections = []
        for lms, world, label in zip(out.multi_hand_landmarks, out.multi_hand_world_landmarks,
                                     out.multi_handedness):
            keypoints_2d = np.array([[p.x * w, p.y * h] for p in lms.landmark], np.float64)
            world_keypoints = np.array([[p.x, p.y, p.z] for p in world.landmark], np.float64)
            cls = label.classification[0]
            # MediaPipe labels assume a mirrored (selfie) image; a robot camera is not mirrored.
            handedness = 'right' if cls.label == 'Left' else 'left'
            detections.append(HandDetection(keypoints_2d, world_keypoints, handedness,
                                            float(cls.score)))
        return detections

    def close(self) -> None:
        self._hands.close()
