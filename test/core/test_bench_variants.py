"""ihoi bench: variant parsing, the interleaved runs' bookkeeping, the object stage in parts."""
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.bench import Variant, parse_variant, run_interleaved
from ihoi_core.sdf.config import InferenceConfig
from ihoi_core.types import PipelineResult


def test_parse_variant():
    assert parse_variant('threads=1,max_points=12000,band_factor=0.2,compile_query=1') == \
        Variant('threads=1,max_points=12000,band_factor=0.2,compile_query=1', 1,
                {'max_points': 12000, 'band_factor': 0.2, 'compile_query': True})
    assert parse_variant('') == Variant('default', 0, {})
    assert parse_variant('folded_query=0') == Variant('folded_query=0', 0, {'folded_query': False})
    assert parse_variant('busy=2,threads=1') == Variant('busy=2,threads=1', 1, {}, 2)
    with pytest.raises(ValueError, match='KEY=VALUE'):
        parse_variant('colour=3')


class FakeModel:
    config = InferenceConfig()


class FakePipeline:
    """Records the object model's max_points at each call."""

    def __init__(self):
        self.object_model = FakeModel()
        self.seen = []

    def __call__(self, image):
        self.seen.append(self.object_model.config.max_points)
        return PipelineResult(None, [], timings_ms={'object': 1.0})


def test_interleaved_alternates_and_restores():
    pipeline = FakePipeline()
    variants = [parse_variant(''), parse_variant('max_points=100')]
    reports = run_interleaved(pipeline, variants, repeats=3, warmup=1)
    assert pipeline.seen == [24000, 100, 100, 24000, 24000, 100, 100, 24000]
    assert {name: r.repeats for name, r in reports.items()} == {'default': 3,
                                                                 'max_points=100': 3}
    assert pipeline.object_model.config == InferenceConfig()


def test_object_stage_parts_times_every_part_of_the_real_stage():
    import torch

    from ihoi_core.bench import OBJECT_PARTS, object_stage_parts
    from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, ModelConfig
    from ihoi_core.sdf.network import HandObjectSDF
    from ihoi_core.sdf.object_model import SDFObjectModel
    from ihoi_core.types import CameraIntrinsics, HandResult

    torch.manual_seed(0)
    small = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8,
                                      stage_channels=(8, 16, 16, 16), pixel_dim=4,
                                      global_dim=8), DecoderConfig(hidden=32))
    c_T_w = np.eye(4)
    c_T_w[:3, 3] = [0.0, 0.0, 0.5]
    hand = HandResult('right', 1.0, np.zeros((15, 3)), 1.0, c_T_w, np.zeros((21, 2)),
                      np.zeros((21, 3)), 0.0, np.zeros((0, 3)), np.zeros((0, 3), np.int32))

    class OneHand:  # the pipeline's interface that object_stage_parts uses
        object_model = SDFObjectModel(model=HandObjectSDF(small),
                                      config=InferenceConfig(chunk_size=256))

        def __call__(self, image):
            return SimpleNamespace(hand=hand, intrinsics=CameraIntrinsics.default_for(
                image.shape[1], image.shape[0]))

    parts, queried = object_stage_parts(OneHand(), repeats=3, warmup=0)
    assert queried == 9 ** 3  # an untrained field is far from zero: the coarse grid only
    assert set(parts) == set(OBJECT_PARTS)
    assert all(len(v) == 3 and min(v) >= 0.0 for v in parts.values())
    np.testing.assert_allclose(np.array(parts['object']),
                               sum(np.array(parts[p]) for p in ('encode', 'queries', 'grid',
                                                                'mesh')), rtol=0.05)


def test_the_depth_bench_alternates_the_modes_and_pairs_their_stages():
    from ihoi_core.bench import (DEPTH_IMAGE, DEPTH_SAMPLE, depth_bench_table,
                                 depth_sample_intrinsics, run_depth_bench)
    from ihoi_core.depth import load_depth_file
    from ihoi_core.image_io import read_image_rgb
    calls = []

    def pipeline(image, intrinsics, depth=None):
        calls.append(depth is not None)
        hand = SimpleNamespace(depth_used=depth is not None)
        return SimpleNamespace(hand=hand, hands=[hand], object_mesh=None,
                               timings_ms={'fit': 10.0 + 5.0 * (depth is not None)})
    intrinsics = depth_sample_intrinsics()
    depth = load_depth_file(DEPTH_SAMPLE)
    assert (intrinsics.width, intrinsics.height) == depth.depth_m.shape[::-1]
    image = read_image_rgb(str(DEPTH_IMAGE))
    reports = run_depth_bench(pipeline, image, str(DEPTH_IMAGE), depth, intrinsics, repeats=3,
                              warmup=1)
    assert calls == [False, True, True, False, False, True, True, False]
    assert reports['rgbd'].depth_used == 3 and reports['rgb'].depth_used == 0
    assert 'placed by depth: 3' in depth_bench_table(reports)
    assert '+5.0' in depth_bench_table(reports).splitlines()[2]
