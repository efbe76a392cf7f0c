"""A second MediaPipe pass on tiles, for hands the full frame misses (small or distant hands).

MediaPipe's palm detector sees the whole image at 192x192, so a hand a tenth of the image side
is a few detector pixels and is missed. Run on a tile, the same hand fills a larger share of the
detector's input. Tiles come in levels of finer grids (2x2, then 3x3, with overlap); a level
runs only while the time budget lasts, and the search stops after the first level that finds a
hand. Detections are mapped back to full-frame pixels and the duplicates of overlapping tiles
(or of the full-frame pass) are dropped.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

Box = tuple[int, int, int, int]  # x0, y0, x1, y1 pixels, x1 and y1 exclusive


@dataclass(frozen=True)
class HandSearchConfig:
    """When and how far the tiled second pass looks."""

    budget_ms: float = 0.0  # time the second pass may add per frame; 0 = off
    # A found hand whose keypoint box side is below this fraction of the image's longer side
    # also starts the search (for other hands) while fewer than max_num_hands were found.
    small_hand_fraction: float = 0.15
    grids: tuple[int, ...] = (2, 3)  # tiles per side of each level, tried in this order
    overlap: float = 0.25  # share of a tile's side that it shares with its neighbour
    duplicate_distance: float = 0.5  # same hand: box centres nearer than this x box side


def tile_boxes(width: int, height: int, grid: int, overlap: float) -> list[Box]:
    """The grid x grid tiles covering a width x height image, neighbours overlapping by
    `overlap` of a tile's side; row by row from the top left. grid 1 is the whole image."""
    boxes = []
    for j in _tile_starts(height, grid, overlap):
        for i in _tile_starts(width, grid, overlap):
            boxes.append((i[0], j[0], i[1], j[1]))
    return boxes


def _tile_starts(length: int, grid: int, overlap: float) -> list[tuple[int, int]]:
    """(start, end) of the grid tiles along one side."""
    side = length / (grid - (grid - 1) * overlap)
    step = side * (1.0 - overlap)
    spans = []
    for k in range(grid):
        start = int(round(k * step))
        end = length if k == grid - 1 else min(int(round(k * step + side)), length)
        spans.append((start, end))
    return spans


def needs_search(found: list, width: int, height: int, max_hands: int,
                 config: HandSearchConfig) -> bool:
    """Whether the second pass should run after the full-frame pass found `found`."""
    if config.budget_ms <= 0:
        return False
    if not found:
        return True
    largest = max(det.box_size_px for det in found)
    return len(found) < max_hands and largest < config.small_hand_fraction * max(width, height)


def is_duplicate(det, others: list, config: HandSearchConfig) -> bool:
    """True when `det` is a hand already in `others` (box centres close, relative to size)."""
    centre = det.keypoints_2d.mean(0)
    for other in others:
        side = max(det.box_size_px, other.box_size_px, 1.0)
        if np.linalg.norm(centre - other.keypoints_2d.mean(0)) < config.duplicate_distance * side:
            return True
    return False


def search_tiles(run: Callable[[np.ndarray], list], image_rgb: np.ndarray, found: list,
                 max_hands: int, config: HandSearchConfig, call_ms: float,
                 clock: Callable[[], float] = time.perf_counter) -> list:
    """`found` plus the new hands that `run` (the detector on one image) finds on tiles.

    A tile runs only when the time spent so far plus the expected cost of one call (the slowest
    call yet, at least `call_ms`, the full-frame pass's) stays within config.budget_ms; levels
    after one that found a hand are skipped. Returned keypoints are in full-frame pixels.
    """
    h, w = image_rgb.shape[:2]
    start = clock()
    expected_ms = call_ms
    hands = list(found)
    for grid in config.grids:
        added = False
        for x0, y0, x1, y1 in tile_boxes(w, h, grid, config.overlap):
            if len(hands) >= max_hands:
                return hands
            if (clock() - start) * 1e3 + expected_ms > config.budget_ms:
                return hands
            before = clock()
            detections = run(np.ascontiguousarray(image_rgb[y0:y1, x0:x1]))
            expected_ms = max(expected_ms, (clock() - before) * 1e3)
            for det in detections:
                det.keypoints_2d = det.keypoints_2d + np.array([x0, y0], np.float64)
                if not is_duplicate(det, hands, config):
                    hands.append(det)
                    added = True
        if added:
            break
    return hands[:max_hands]
