"""The embedded demo input: one 640x480 render of a hand holding an object, with its truth.

`make_demo_image` renders candidates (third-person, calm backgrounds so the PNG stays small) and
keeps the first that MediaPipe detects as a right hand with small keypoint error on the image and
on perturbed copies of it (rescaled, darker, JPEG-compressed): a reliable test input.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ihoi_core.data.grasp import GraspStats, synthesize
from ihoi_core.data.sample import ObjectSpec, SampleConfig, SampleMaker
from ihoi_core.data.scene import render_grasp

FAMILIES = ('bottle', 'mug', 'cylinder', 'box')


def _png(image: np.ndarray) -> bytes:
    return cv2.imencode('.png', image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes()


def _perturbed(image: np.ndarray) -> list[np.ndarray]:
    h, w = image.shape[:2]
    small = cv2.resize(cv2.resize(image, (w * 3 // 4, h * 3 // 4)), (w, h))
    dark = (image.astype(np.float32) * 0.8).astype(np.uint8)
    _, buf = cv2.imencode('.jpg', image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 70])
    jpeg = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return [image, small, dark, jpeg]


def depth_path(image_png: Path) -> Path:
    """Where the render's aligned depth lies: NAME_depth.png beside NAME.png (16-bit, mm)."""
    return Path(image_png).with_name(Path(image_png).stem + '_depth.png')


def make_demo_image(out_png: Path, seed: int = 0, max_candidates: int = 60,
                    max_error_px: float = 8.0) -> dict:
    """Write out_png, its depth (depth_path: the render's clean depth in millimetres, 0 = no
    surface) and out_png with .json (intrinsics, truth); returns the JSON dict."""
    from ihoi_core.mediapipe_hands import DetectorConfig, MediaPipeHands
    config = SampleConfig()
    scene = replace(config.scene, width=640, height=480, egocentric_fraction=0.0,
                    hand_box_range=(0.22, 0.3), supersample=3, sleeve_probability=0.0,
                    max_noise=0.7)
    detector = MediaPipeHands(DetectorConfig(retry_padded=False))
    maker = SampleMaker(config)
    for i in range(max_candidates):
        family = FAMILIES[i % len(FAMILIES)]
        spec = ObjectSpec(f'{family}_demo{i}', family, seed * 1000 + i)
        obj, geo = maker.object(spec)
        rng = np.random.default_rng([seed, i])
        grasp = synthesize(maker.geom, geo, rng, config.grasp, GraspStats())
        if grasp is None or grasp.grasp_type not in ('power_wrap', 'precision_pinch'):
            continue
        view = None
        for _ in range(10):  # a calm background keeps the PNG small
            attempt = render_grasp(rng, maker.geom, grasp, obj, scene,
                                   occluded=geo.occluder(grasp.w_T_o))
            if attempt is not None and len(_png(attempt.image)) < 290_000:
                view = attempt
                break
        if view is None:
            continue
        errors = []
        for image in _perturbed(view.image):
            dets = [d for d in detector.detect(image) if d.handedness == 'right']
            errors.append(min((float(np.linalg.norm(d.keypoints_2d - view.keypoints_2d,
                                                    axis=1).mean()) for d in dets),
                              default=np.inf))
        if max(errors) > max_error_px:
            continue
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        out_png.write_bytes(_png(view.image))
        depth_mm = np.round(np.asarray(view.depth, np.float64) * 1000.0)
        cv2.imwrite(str(depth_path(out_png)), np.clip(depth_mm, 0, 65535).astype(np.uint16),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        intr = view.intrinsics
        truth = {
            'image': out_png.name,
            'intrinsics': {'fx': intr.fx, 'fy': intr.fy, 'cx': intr.cx, 'cy': intr.cy,
                           'width': intr.width, 'height': intr.height},
            'handedness': 'right',
            'articulation': grasp.articulation.round(6).tolist(),
            'hand_scale': round(grasp.scale, 6),
            'c_T_w': view.c_T_w.round(6).tolist(),
            'keypoints_2d': view.keypoints_2d.round(2).tolist(),
            'object_family': obj.family, 'grasp_type': grasp.grasp_type,
            'mediapipe_keypoint_error_px': [round(e, 2) for e in errors],
            'made_by': f'ihoi data demo-image --seed {seed} (candidate {i})',
        }
        out_png.with_suffix('.json').write_text(json.dumps(truth, indent=1) + '\n')
        detector.close()
        return truth
    detector.close()
    raise RuntimeError(f'no candidate among {max_candidates} passed the detection checks')
