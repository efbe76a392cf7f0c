"""ihoi bench --compare: variant parsing and the interleaved runs' bookkeeping."""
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
