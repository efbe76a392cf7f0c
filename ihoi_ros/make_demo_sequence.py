"""Build the bundled demo sequence (ihoi_core/assets/demo_sequence.mcap), or any test sequence.

The demo sequence is the project's demo render (ihoi_core/assets/demo_hand.png, made by the
data engine with its depth, demo_hand_depth.png) seen by a slowly moving camera: each frame is
a shifted, slightly zoomed crop of it, with intrinsics that follow the crop (starting from the
render's JSON sidecar), plus a few out-of-focus frames in which no hand can be seen. It is
recorded as an RGB-D camera's driver would: sensor_msgs/CompressedImage (jpeg) on
/camera/image_raw/compressed, sensor_msgs/CameraInfo on /camera/camera_info, and the aligned
depth (16UC1 mm, 160x120: the node rescales it) on /camera/aligned_depth_to_color/image_raw
with the frame's stamp, at 10 Hz.

    python -m ihoi_ros.make_demo_sequence                      # rebuild the bundled sequence
    python -m ihoi_ros.make_demo_sequence -o /tmp/b300 --frames 300 --size 640x480 --raw \
        --storage sqlite3                                      # a benchmark bag (rgb8 Images)
    python -m ihoi_ros.make_demo_sequence -o my_bag --images photos/*.jpg   # from your images

The output is a bare .mcap file when the name ends in .mcap, else a rosbag2 folder.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ihoi_core.types import CameraIntrinsics

ASSETS = Path(__file__).resolve().parents[1] / 'ihoi_core' / 'assets'
SAMPLE_IMAGE = ASSETS / 'sample_hand.png'
# the bundled sequence's render, with its depth beside it (ihoi data demo-image writes both)
DEMO_IMAGE = ASSETS / 'demo_hand.png'
DEMO_SEQUENCE = ASSETS / 'demo_sequence.mcap'
IMAGE_TOPIC = '/camera/image_raw'
CAMERA_INFO_TOPIC = '/camera/camera_info'
DEPTH_TOPIC = '/camera/aligned_depth_to_color/image_raw'  # 16UC1 mm, as a RealSense names it
FRAME_ID = 'camera_optical_frame'
START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: a fixed time, so rebuilds are identical


@dataclass(frozen=True)
class SequenceConfig:
    """How the frames of a sequence are made and recorded."""

    frames: int = 12  # frames in the sequence
    width: int = 640  # output image size, pixels
    height: int = 480
    rate_hz: float = 10.0  # frame rate of the recorded stamps
    compressed: bool = True  # CompressedImage (True) or rgb8 Image (False)
    compression: str = 'jpeg'  # 'jpeg' or 'png' when compressed
    jpeg_quality: int = 85
    blurred_every: int = 5  # every n-th frame (from the 3rd) is out of focus: no hand visible
    motion_px: float = 0.06  # camera motion, as a share of the image width (peak)
    zoom: float = 0.08  # zoom range around 1.0 (peak)
    # with a depth image: its width on DEPTH_TOPIC (same aspect; the node rescales it). A
    # quarter of 640 keeps the bundled bag small (raw 16UC1, 38 kB a frame)
    depth_width: int = 160


def camera_path(config: SequenceConfig) -> list[tuple[float, float, float, bool]]:
    """Per frame (dx, dy, zoom, blurred): a smooth, repeatable pan/zoom."""
    phases = np.linspace(0.0, 2.0 * np.pi, config.frames, endpoint=False)
    return [(config.motion_px * np.sin(p), 0.5 * config.motion_px * np.sin(2 * p),
             1.0 + config.zoom * np.sin(p + 1.0),
             config.blurred_every > 0 and i % config.blurred_every == 2)
            for i, p in enumerate(phases)]


def view(image_rgb: np.ndarray, intrinsics: CameraIntrinsics, dx: float, dy: float, zoom: float,
         width: int, height: int, interpolation: int = cv2.INTER_AREA
         ) -> tuple[np.ndarray, CameraIntrinsics]:
    """The image as a camera shifted by (dx, dy) image widths and zoomed would see it, resized to
    width x height, with the matching intrinsics (a crop and scale: an exact pinhole camera)."""
    h, w = image_rgb.shape[:2]
    scale = zoom * max(width / w, height / h)  # output pixels per source pixel, covering
    # Affine map source -> output: u' = scale * (u - cu) + width / 2, cu = centre + shift.
    cu, cv = w / 2 + dx * w, h / 2 + dy * w
    matrix = np.array([[scale, 0, width / 2 - scale * cu], [0, scale, height / 2 - scale * cv]])
    out = cv2.warpAffine(image_rgb, matrix, (width, height), flags=interpolation,
                         borderMode=cv2.BORDER_REFLECT)
    new = CameraIntrinsics(intrinsics.fx * scale, intrinsics.fy * scale,
                           scale * intrinsics.cx + matrix[0, 2],
                           scale * intrinsics.cy + matrix[1, 2], width, height)
    return out, new


def demo_frames(image_rgb: np.ndarray, config: SequenceConfig,
                intrinsics: CameraIntrinsics | None = None
                ) -> list[tuple[np.ndarray, CameraIntrinsics]]:
    """The frames of a sequence from one image (intrinsics default: focal = longer side)."""
    h, w = image_rgb.shape[:2]
    intrinsics = intrinsics or CameraIntrinsics.default_for(w, h)
    frames = []
    for dx, dy, zoom, blurred in camera_path(config):
        frame, frame_intrinsics = view(image_rgb, intrinsics, dx, dy, zoom, config.width,
                                       config.height)
        if blurred:  # defocus: the hand is a blur MediaPipe cannot see
            frame = cv2.GaussianBlur(frame, (0, 0), sigmaX=config.width / 12)
        frames.append((frame, frame_intrinsics))
    return frames


def depth_frames(depth_mm: np.ndarray, config: SequenceConfig) -> list[np.ndarray]:
    """The aligned depth (uint16 mm) of each frame of demo_frames: the same crop and scale
    (nearest neighbour: no reading is invented at an edge; a zoom keeps the metric depth), at
    config.depth_width. The defocused frames keep theirs: a depth sensor is not defocused."""
    height = round(config.depth_width * config.height / config.width)
    intrinsics = CameraIntrinsics.default_for(depth_mm.shape[1], depth_mm.shape[0])
    out = []
    for dx, dy, zoom, _ in camera_path(config):
        frame, _ = view(depth_mm, intrinsics, dx, dy, zoom, config.width, config.height,
                        cv2.INTER_NEAREST)
        out.append(cv2.resize(frame, (config.depth_width, height),
                              interpolation=cv2.INTER_NEAREST))
    return out


def image_frames(paths: list[str], config: SequenceConfig
                 ) -> list[tuple[np.ndarray, CameraIntrinsics]]:
    """One frame per image file, resized to fit config's size (aspect kept, padded)."""
    from ihoi_core.image_io import read_image_rgb
    frames = []
    for path in paths:
        image = read_image_rgb(path)
        h, w = image.shape[:2]
        scale = min(config.width / w, config.height / h)
        resized = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                             interpolation=cv2.INTER_AREA)
        canvas = np.zeros((config.height, config.width, 3), np.uint8)
        top = (config.height - resized.shape[0]) // 2
        left = (config.width - resized.shape[1]) // 2
        canvas[top:top + resized.shape[0], left:left + resized.shape[1]] = resized
        focal = max(w, h) * scale
        frames.append((canvas, CameraIntrinsics(focal, focal, config.width / 2,
                                                config.height / 2, config.width,
                                                config.height)))
    return frames


def write_sequence(path: Path, frames: list[tuple[np.ndarray, CameraIntrinsics]],
                   config: SequenceConfig, storage: str = 'mcap',
                   depths: list[np.ndarray] | None = None) -> Path:
    """Record `frames` as a camera driver would; returns the bag written (file or folder).
    depths: an aligned uint16 mm depth image per frame, on DEPTH_TOPIC with the frame's
    stamp."""
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    from ihoi_ros.bag_io import BagWriter
    from ihoi_ros.cdr import serialize
    from ihoi_ros.compressed_image import rgb_to_compressed_fields
    from ihoi_ros.image_conversion import rgb_to_image_fields
    path = Path(path)
    bare_file = path.suffix in ('.mcap', '.db3')
    if path.exists():
        raise FileExistsError(f'{path} exists')
    if bare_file:
        storage = 'mcap' if path.suffix == '.mcap' else 'sqlite3'
    folder = Path(tempfile.mkdtemp(prefix='ihoi_seq_')) / 'bag' if bare_file else path
    image_topic = IMAGE_TOPIC + ('/compressed' if config.compressed else '')
    writer = BagWriter(folder, storage)
    try:
        writer.add_topic(CAMERA_INFO_TOPIC, 'sensor_msgs/msg/CameraInfo')
        writer.add_topic(image_topic, 'sensor_msgs/msg/CompressedImage' if config.compressed
                         else 'sensor_msgs/msg/Image')
        if depths is not None:
            writer.add_topic(DEPTH_TOPIC, 'sensor_msgs/msg/Image')
        for index, (frame, intrinsics) in enumerate(frames):
            stamp_ns = START_NS + round(index * 1e9 / config.rate_hz)
            info = CameraInfo(width=intrinsics.width, height=intrinsics.height,
                              distortion_model='plumb_bob', d=[0.0] * 5,
                              k=intrinsics.K.reshape(-1).tolist(),
                              r=np.eye(3).reshape(-1).tolist(),
                              p=np.hstack([intrinsics.K, np.zeros((3, 1))]).reshape(-1).tolist())
            info.header.stamp.sec, info.header.stamp.nanosec = divmod(stamp_ns, 10**9)
            info.header.frame_id = FRAME_ID
            if config.compressed:
                image = CompressedImage(**rgb_to_compressed_fields(
                    frame, config.compression, config.jpeg_quality))
            else:
                image = Image(**rgb_to_image_fields(frame))
            image.header = info.header
            writer.write(CAMERA_INFO_TOPIC, stamp_ns, serialize(info))
            writer.write(image_topic, stamp_ns + 1000, serialize(image))  # 1 us later
            if depths is not None:  # a depth sensor's driver: the colour frame's stamp
                depth = depths[index]
                message = Image(height=depth.shape[0], width=depth.shape[1], encoding='16UC1',
                                step=depth.shape[1] * 2,
                                data=np.ascontiguousarray(depth, '<u2').tobytes())
                message.header = info.header
                writer.write(DEPTH_TOPIC, stamp_ns + 500, serialize(message))  # before it
    finally:
        writer.close({'ihoi.tool': 'ihoi_ros.make_demo_sequence'})
    if bare_file:
        shutil.move(str(next(folder.glob(f'*{path.suffix}'))), path)
        shutil.rmtree(folder.parent)
    return path


def sidecar_intrinsics(image_path: str) -> CameraIntrinsics | None:
    """The intrinsics in the JSON file beside a render (the data engine writes one), if any."""
    sidecar = Path(image_path).with_suffix('.json')
    if not sidecar.is_file():
        return None
    values = json.loads(sidecar.read_text()).get('intrinsics')
    return CameraIntrinsics(**values) if values else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ihoi_ros.make_demo_sequence',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('-o', '--output', default=str(DEMO_SEQUENCE),
                        help='.mcap file or rosbag2 folder to write (default: the bundled one)')
    parser.add_argument('--image', default=str(DEMO_IMAGE),
                        help='the image the camera moves over (default: the demo render); '
                        'NAME_depth.png beside it (16-bit mm) becomes the depth topic')
    parser.add_argument('--images', nargs='+', default=None,
                        help='instead: one frame per image file, in this order')
    parser.add_argument('--frames', type=int, default=SequenceConfig.frames)
    parser.add_argument('--size', default='640x480', help='WIDTHxHEIGHT of the frames')
    parser.add_argument('--raw', action='store_true', help='rgb8 Images instead of jpeg')
    parser.add_argument('--png', action='store_true', help='png instead of jpeg')
    parser.add_argument('--rate', type=float, default=SequenceConfig.rate_hz, help='Hz')
    parser.add_argument('--storage', choices=('sqlite3', 'mcap'), default='mcap',
                        help='for a folder output')
    parser.add_argument('--force', action='store_true', help='replace an existing output')
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split('x'))
    config = SequenceConfig(frames=args.frames, width=width, height=height, rate_hz=args.rate,
                            compressed=not args.raw, compression='png' if args.png else 'jpeg')
    output = Path(args.output)
    if output.exists() and args.force:
        shutil.rmtree(output) if output.is_dir() else output.unlink()
    depths = None
    if args.images:
        frames = image_frames(args.images, config)
    else:
        from ihoi_core.image_io import read_image_rgb
        if not Path(args.image).is_file():
            print(f'error: {args.image} not found (the data engine writes the sample render)',
                  file=sys.stderr)
            return 1
        frames = demo_frames(read_image_rgb(args.image), config, sidecar_intrinsics(args.image))
        depth_png = Path(args.image).with_name(Path(args.image).stem + '_depth.png')
        if depth_png.is_file():  # the data engine writes the render's depth beside it
            depths = depth_frames(cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED), config)
    try:
        write_sequence(output, frames, config, args.storage, depths)
    except FileExistsError as error:
        print(f'error: {error}; pass --force to replace it', file=sys.stderr)
        return 1
    size = sum(p.stat().st_size for p in ([output] if output.is_file() else output.rglob('*')))
    print(f'wrote {output}: {len(frames)} frames, {size / 1024:.0f} KiB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
