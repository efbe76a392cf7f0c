"""Pair colour frames with aligned depth images by header stamp (message_filters has no wheel).

ApproximateTime-style, for one colour and one depth stream: the depth messages wait in a
short buffer; a colour frame takes the depth whose stamp is nearest its own, if within the
tolerance. Each depth message pairs once. A frame whose depth may still be on its way (none
buffered at or after its stamp) waits for it up to `wait_s`. After a wait in vain, frames stop
waiting once no depth has arrived for `dead_after_s`, so a dead depth stream costs about that
long of waits, and one frame without its depth does not cost the next one its depth. Also the
conversion of a depth sensor_msgs/Image (16UC1 millimetres, 32FC1 metres; `step` padding and
byte order honoured) to a DepthImage.
Every reason a frame gets no depth raises or returns an InputError whose kind names it
('depth missing', 'depth stale', 'depth encoding', ...), so the node can warn per cause, count
it on /diagnostics and run the frame RGB-only.
"""
from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from ihoi_core.depth import DepthImage, depth_from_raw
from ihoi_core.types import InputError

DEPTH_ENCODINGS = {'16UC1': np.dtype('<u2'), 'mono16': np.dtype('<u2'),
                   '32FC1': np.dtype('<f4')}


def stamp_ns(header) -> int:
    """A std_msgs/Header's stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def depth_image_to_array(msg) -> np.ndarray:
    """The raw (H, W) array of a depth sensor_msgs/Image (uint16 or float32, native order)."""
    encoding = str(msg.encoding)
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(f'unsupported depth encoding {InputError.quote(encoding)}; supported: '
                         f"{', '.join(DEPTH_ENCODINGS)}", 'depth encoding')
    dtype = DEPTH_ENCODINGS[encoding].newbyteorder('>' if msg.is_bigendian else '<')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * dtype.itemsize
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if height == 0 or width == 0 or step < row_bytes or len(data) < step * height:
        raise InputError(f'depth image {width}x{height} step {step} does not fit its '
                         f'{len(data)} bytes ({encoding})', 'depth step')
    rows = data[:step * height].reshape(height, step)[:, :row_bytes]
    return np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(
        dtype.newbyteorder('='))


class DepthPairer:
    """The depth buffer; `add` from the depth callback, `take` from the worker (thread-safe)."""

    def __init__(self, tolerance_s: float, depth_scale: float = 0.0, buffer_size: int = 8,
                 wait_s: float = 0.0, dead_after_s: float = 2.0):
        self.tolerance_ns = int(round(tolerance_s * 1e9))
        self.depth_scale = depth_scale
        self.wait_s = wait_s
        self.dead_after_s = dead_after_s
        self._buffer: deque = deque(maxlen=buffer_size)  # (stamp_ns, msg), arrival order
        self._arrived = threading.Condition()
        self._waited_in_vain = False
        self._last_arrival_s = -float('inf')  # time.monotonic() of the newest depth message

    def add(self, msg) -> None:
        with self._arrived:
            self._buffer.append((stamp_ns(msg.header), msg))
            self._waited_in_vain = False
            self._last_arrival_s = time.monotonic()
            self._arrived.notify_all()

    def _stream_dead(self) -> bool:
        return self._waited_in_vain and \
            time.monotonic() - self._last_arrival_s >= self.dead_after_s

    def _has_depth_from(self, image_stamp_ns: int) -> bool:
        return any(stamp >= image_stamp_ns for stamp, _ in self._buffer)

    def take(self, image_stamp_ns: int):
        """The depth message paired with a colour frame's stamp (removed from the buffer, with
        every older one); InputError 'depth missing' or 'depth stale' if there is none."""
        with self._arrived:
            if self.wait_s > 0 and not self._stream_dead():
                self._waited_in_vain = not self._arrived.wait_for(
                    lambda: self._has_depth_from(image_stamp_ns), self.wait_s)
            if not self._buffer:
                raise InputError('no depth image to pair (none received, or all paired)',
                                 'depth missing')
            offsets = [abs(stamp - image_stamp_ns) for stamp, _ in self._buffer]
            best = int(np.argmin(offsets))
            if offsets[best] > self.tolerance_ns:
                raise InputError(f'nearest depth image is {offsets[best] / 1e6:.1f} ms from the '
                                 f'frame (tolerance {self.tolerance_ns / 1e6:.1f} ms)',
                                 'depth stale')
            msg = self._buffer[best][1]
            for _ in range(best + 1):
                self._buffer.popleft()
            return msg

    def depth_for(self, image_header) -> DepthImage:
        """The paired, converted depth image of a colour frame (InputError naming the cause
        when there is none or it is unusable)."""
        msg = self.take(stamp_ns(image_header))
        return depth_from_raw(depth_image_to_array(msg), self.depth_scale)
