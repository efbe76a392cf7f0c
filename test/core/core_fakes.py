"""Stand-ins the core tests share."""
from ihoi_core.mediapipe_hands import HandDetection


class KnownHands:
    """A detector that reports fixed hands: the pipeline's other stages stay real."""

    def __init__(self, detections):
        self.detections = detections

    def detect(self, image_rgb):
        return [HandDetection(d.keypoints_2d.copy(), d.world_keypoints.copy(), d.handedness,
                              d.score) for d in self.detections]

    def close(self):
        pass
