"""Hand tracks across the frames of one camera stream: stable ids for the hands a frame finds.

Each frame's hands are matched to the live tracks by the mean distance of their 2D keypoints,
in units of the track's box size, plus a penalty for a different side; pairs beyond the motion
gate are never matched (Hungarian assignment on that cost). A track not seen for up to
`keep_lost_s` can take back a hand with its id, with a wider gate, when it is the only lost track
of that side and the hand the only unmatched one of that side. A stamp going backwards or a gap
longer than `reset_gap_s` (a looping bag, a paused stream) drops every track.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from ihoi_core.types import HandResult

_NO_MATCH = 1e6  # assignment cost of a pair beyond the gate


@dataclass(frozen=True)
class TrackerConfig:
    """How hands are matched to tracks."""

    gate: float = 0.6  # largest mean keypoint motion per frame, in box sizes, for a match
    side_penalty: float = 0.3  # cost added when the side differs (MediaPipe can flip it)
    keep_lost_s: float = 1.0  # a lost track can take back a hand for this long
    return_gate: float = 3.0  # the gate (box sizes) for a hand coming back to a lost track
    reset_gap_s: float = 2.0  # a longer gap between frames (or a stamp going back) resets


@dataclass
class Track:
    """One hand followed over frames."""

    track_id: int
    handedness: str
    keypoints_2d: np.ndarray  # (21, 2) pixels, at the last frame it was seen
    box_size_px: float
    last_seen_s: float
    frames: int = 1  # frames it was seen in


@dataclass
class Assignment:
    """A frame's hands and their track ids (same order), and why tracks ended."""

    track_ids: list[int]
    new: list[bool]  # True where the track started (or restarted after a reset) in this frame
    reset: bool = False  # every track was dropped before this frame (time jump)
    ended: list[int] = field(default_factory=list)  # ids of tracks dropped in this frame


def keypoint_cost(track: Track, hand: HandResult, side_penalty: float) -> float:
    """Mean 2D keypoint distance in the track's box sizes, plus the side penalty."""
    motion = np.linalg.norm(hand.keypoints_2d - track.keypoints_2d, axis=1).mean()
    cost = float(motion / max(track.box_size_px, 1.0))
    return cost + (side_penalty if hand.handedness != track.handedness else 0.0)


class HandTracker:
    """Assigns track ids to each frame's hands; one instance per camera stream."""

    def __init__(self, config: TrackerConfig = TrackerConfig()):
        self.config = config
        self.tracks: dict[int, Track] = {}
        self.next_id = 0
        self.last_stamp_s: float | None = None

    def reset(self) -> list[int]:
        """Drop every track (ids are not reused); returns the dropped ids."""
        ended = sorted(self.tracks)
        self.tracks.clear()
        self.last_stamp_s = None
        return ended

    def update(self, hands: list[HandResult], stamp_s: float) -> Assignment:
        """Track ids for `hands`, seen at stamp_s (seconds, the image stamp)."""
        cfg = self.config
        ended, reset = [], False
        if self.last_stamp_s is not None and not (
                0.0 <= stamp_s - self.last_stamp_s <= cfg.reset_gap_s):
            ended, reset = self.reset(), True
        previous_s, self.last_stamp_s = self.last_stamp_s, stamp_s
        live = [t for t in self.tracks.values() if t.last_seen_s == previous_s]
        ids: list[int | None] = [None] * len(hands)
        self._match(hands, live, ids, cfg.gate)
        lost = [t for t in self.tracks.values()
                if t not in live and stamp_s - t.last_seen_s <= cfg.keep_lost_s]
        self._rematch(hands, lost, ids)
        new = [i is None for i in ids]
        for k, hand in enumerate(hands):
            if ids[k] is None:
                ids[k] = self.next_id
                self.next_id += 1
                self.tracks[ids[k]] = Track(ids[k], hand.handedness, hand.keypoints_2d,
                                            hand.box_size_px, stamp_s, 0)
            track = self.tracks[ids[k]]
            track.handedness, track.keypoints_2d = hand.handedness, hand.keypoints_2d
            track.box_size_px, track.last_seen_s = hand.box_size_px, stamp_s
            track.frames += 1
        for track_id in [t for t, track in self.tracks.items()
                         if stamp_s - track.last_seen_s > cfg.keep_lost_s]:
            del self.tracks[track_id]
            ended.append(track_id)
        return Assignment(ids, new, reset, ended)

    def _match(self, hands: list[HandResult], tracks: list[Track], ids: list, gate: float):
        """Hungarian assignment of hands to live tracks within the gate (fills ids)."""
        if not hands or not tracks:
            return
        cost = np.array([[keypoint_cost(t, h, self.config.side_penalty) for t in tracks]
                         for h in hands])
        cost = np.where(cost <= gate, cost, _NO_MATCH)
        for row, col in zip(*linear_sum_assignment(cost)):
            if cost[row, col] < _NO_MATCH:
                ids[row] = tracks[col].track_id

    def _rematch(self, hands: list[HandResult], lost: list[Track], ids: list):
        """A returning hand takes a lost track's id when that pairing is the only one of its
        side and within the return gate."""
        for side in ('left', 'right'):
            side_lost = [t for t in lost if t.handedness == side]
            side_hands = [k for k, h in enumerate(hands) if ids[k] is None and h.handedness == side]
            if len(side_lost) == 1 and len(side_hands) == 1:
                track, k = side_lost[0], side_hands[0]
                if keypoint_cost(track, hands[k], 0.0) <= self.config.return_gate:
                    ids[k] = track.track_id
