"""Hand tracks across the frames of one camera stream: stable ids for the hands a frame finds.

Each frame's hands are matched to the tracks by the mean distance of their 2D keypoints to the
track's keypoints predicted at constant velocity, in units of the larger of the two box sizes
(MediaPipe's keypoints sometimes collapse onto a part of the hand for a frame), plus a
penalty for a different side; pairs beyond the motion gate (wider for each frame a track was not
seen, e.g. hidden behind the other hand) are never matched (Hungarian assignment on that cost).
A track not seen for up to `keep_lost_s` can also take back a hand with its id, with a wider
gate, when it is the only lost track of that side and the hand the only unmatched one of that
side (a hand that left the image and came back). A stamp going backwards or a gap
longer than `reset_gap_s` (a looping bag, a paused stream) drops every track.
Where an aligned depth image placed both the hand and the track's last depth-placed hand, a
wrist farther away than a hand moves in the time between (`wrist_gate_m` plus `wrist_speed_m_s`
per second) adds to the cost: that tells apart two hands that overlap in the image at different
distances, which the 2D keypoints cannot. It never rejects a match on its own, as a depth
placement now and then fails by some centimetres (an occluder, collapsed keypoints).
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
    side_penalty: float = 0.1  # cost added when the side differs (MediaPipe often flips it)
    keep_lost_s: float = 1.0  # a lost track can take back a hand for this long
    return_gate: float = 3.0  # the gate (box sizes) for a hand coming back to a lost track
    gate_growth: float = 0.25  # the gate grows by this per frame a track was not seen
    missed_penalty: float = 0.1  # cost per frame a track was not seen (favours continuity)
    max_predict_s: float = 0.3  # constant-velocity prediction of a lost track up to this long
    velocity_smoothing: float = 0.5  # share of the newest frame in the velocity estimate
    reset_gap_s: float = 2.0  # a longer gap between frames (or a stamp going back) resets
    wrist_gate_m: float = 0.05  # with depth: wrist motion that costs nothing, plus ...
    wrist_speed_m_s: float = 0.5  # ... this much per second since the track's last depth wrist
    wrist_cost_per_m: float = 50.0  # cost per metre beyond that (2 cm = a box of 2D motion)


@dataclass
class Track:
    """One hand followed over frames."""

    track_id: int
    handedness: str
    keypoints_2d: np.ndarray  # (21, 2) pixels, at the last frame it was seen
    box_size_px: float
    last_seen_s: float
    frames: int = 1  # frames it was seen in
    velocity_px_s: np.ndarray = field(default_factory=lambda: np.zeros(2))  # keypoint mean
    missed: int = 0  # frames since it was last seen
    c_wrist_m: np.ndarray | None = None  # (3,) camera-frame wrist of its last depth-placed hand
    wrist_stamp_s: float = 0.0  # ... and when that hand was seen

    def predicted(self, stamp_s: float, max_predict_s: float) -> np.ndarray:
        """(21, 2) keypoints expected at stamp_s (constant velocity, for max_predict_s)."""
        dt_s = min(stamp_s - self.last_seen_s, max_predict_s)
        return self.keypoints_2d + self.velocity_px_s * dt_s


@dataclass
class Assignment:
    """A frame's hands and their track ids (same order), and why tracks ended."""

    track_ids: list[int]
    new: list[bool]  # True where the track started (or restarted after a reset) in this frame
    reset: bool = False  # every track was dropped before this frame (time jump)
    ended: list[int] = field(default_factory=list)  # ids of tracks dropped in this frame


def wrist_excess_m(track: Track, hand: HandResult, stamp_s: float, config: TrackerConfig
                   ) -> float:
    """How far (metres) the hand's wrist is beyond the reach of the track's last depth-placed
    wrist, where depth placed both; 0 otherwise."""
    if track.c_wrist_m is None or not hand.depth_used:
        return 0.0
    reach_m = config.wrist_gate_m + config.wrist_speed_m_s * (stamp_s - track.wrist_stamp_s)
    return max(float(np.linalg.norm(hand.c_T_w[:3, 3] - track.c_wrist_m)) - reach_m, 0.0)


def keypoint_cost(track: Track, hand: HandResult, side_penalty: float,
                  track_keypoints: np.ndarray | None = None) -> float:
    """Mean 2D keypoint distance (to track_keypoints, default the last seen ones) in box
    sizes (the larger of the track's and the hand's), plus the side penalty."""
    reference = track.keypoints_2d if track_keypoints is None else track_keypoints
    motion = np.linalg.norm(hand.keypoints_2d - reference, axis=1).mean()
    cost = float(motion / max(track.box_size_px, hand.box_size_px, 1.0))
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
        self.last_stamp_s = stamp_s
        ids: list[int | None] = [None] * len(hands)
        self._match(hands, list(self.tracks.values()), ids, stamp_s)
        taken = set(ids)
        lost = [t for t in self.tracks.values() if t.missed > 0 and t.track_id not in taken]
        self._rematch(hands, lost, ids)
        new = [i is None for i in ids]
        for k, hand in enumerate(hands):
            if ids[k] is None:
                ids[k] = self.next_id
                self.next_id += 1
                self.tracks[ids[k]] = Track(ids[k], hand.handedness, hand.keypoints_2d,
                                            hand.box_size_px, stamp_s, 0)
            track = self.tracks[ids[k]]
            if track.frames > 0 and stamp_s > track.last_seen_s:
                velocity = (hand.keypoints_2d - track.keypoints_2d).mean(0) / (
                    stamp_s - track.last_seen_s)
                track.velocity_px_s = (cfg.velocity_smoothing * velocity
                                       + (1 - cfg.velocity_smoothing) * track.velocity_px_s)
            track.handedness, track.keypoints_2d = hand.handedness, hand.keypoints_2d
            track.box_size_px, track.last_seen_s = hand.box_size_px, stamp_s
            if hand.depth_used:
                track.c_wrist_m, track.wrist_stamp_s = hand.c_T_w[:3, 3].copy(), stamp_s
            track.frames += 1
            track.missed = -1  # 0 after the increment below
        for track in self.tracks.values():
            track.missed += 1
        for track_id in [t for t, track in self.tracks.items()
                         if stamp_s - track.last_seen_s > cfg.keep_lost_s]:
            del self.tracks[track_id]
            ended.append(track_id)
        return Assignment(ids, new, reset, ended)

    def _match(self, hands: list[HandResult], tracks: list[Track], ids: list, stamp_s: float):
        """Hungarian assignment of hands to tracks within their gates (fills ids)."""
        if not hands or not tracks:
            return
        cfg = self.config
        expected = [t.predicted(stamp_s, cfg.max_predict_s) for t in tracks]
        cost = np.array([[keypoint_cost(t, h, cfg.side_penalty, e) + cfg.missed_penalty * t.missed
                          for t, e in zip(tracks, expected)] for h in hands])
        gates = np.array([cfg.gate * (1.0 + cfg.gate_growth * t.missed) for t in tracks])
        wrist = np.array([[cfg.wrist_cost_per_m * wrist_excess_m(t, h, stamp_s, cfg)
                           for t in tracks] for h in hands])
        cost = np.where(cost <= gates[None], cost + wrist, _NO_MATCH)
        for row, col in zip(*linear_sum_assignment(cost)):
            if cost[row, col] < _NO_MATCH:
                ids[row] = tracks[col].track_id

    def _rematch(self, hands: list[HandResult], lost: list[Track], ids: list):
        """A returning hand takes a lost track's id when that pairing is the only one of its
        side and within the return gate."""
        for side in ('left', 'right'):
            side_lost = [t for t in lost if t.handedness == side]
            side_hands = [k for k, h in enumerate(hands)
                          if ids[k] is None and h.handedness == side]
            if len(side_lost) == 1 and len(side_hands) == 1:
                track, k = side_lost[0], side_hands[0]
                if keypoint_cost(track, hands[k], 0.0) <= self.config.return_gate:
                    ids[k] = track.track_id
