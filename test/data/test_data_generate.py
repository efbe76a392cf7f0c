"""Dataset generation: plan and splits, same seed -> same bytes, resume, shard contents."""
import json
from dataclasses import replace

import numpy as np
import pytest

from ihoi_core.data.format import read_shard
from ihoi_core.data.generate import GenerateConfig, generate
from ihoi_core.data.plan import PlanConfig, make_plan, object_specs, split_counts
from ihoi_core.data.sample import SampleConfig
from ihoi_core.frames import normalized_to_wrist


def test_plan_splits_by_object_and_family():
    config = PlanConfig(n=3000, seed=3, heldout_families=('cone', 'torus'))
    counts = split_counts(config)
    assert sum(counts.values()) == 3000 and counts['heldout_family'] == 150
    specs = object_specs(config)
    ids = {split: {s.object_id for s in objs} for split, objs in specs.items()}
    names = list(ids)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not ids[a] & ids[b], f'objects shared by {a} and {b}'
    assert {s.family for s in specs['heldout_family']} == {'cone', 'torus'}
    assert not {s.family for s in specs['train']} & {'cone', 'torus'}
    shards = make_plan(config)
    assert sum(s.count for s in shards) == 3000
    assert all(len({o.object_id for o in s.objects}) >= 1 for s in shards)
    assert make_plan(config)[5].objects == shards[5].objects  # a pure function of the settings


def _small(out, seed=0):
    sample = SampleConfig(run_mediapipe=False)
    sample = replace(sample, scene=replace(sample.scene, width=96, height=96),
                     sdf=replace(sample.sdf, num_points=256, num_surface=128))
    plan = PlanConfig(n=6, seed=seed, shard_size=3, grasps_per_object=2)
    return GenerateConfig(out=str(out), plan=plan, sample=sample, progress=False)


def test_same_seed_same_bytes_and_resume(tmp_path):
    generate(_small(tmp_path / 'a'))
    generate(_small(tmp_path / 'b'))
    shards = sorted(p.name for p in (tmp_path / 'a').glob('shard_*.npz'))
    assert len(shards) == 2
    for name in shards:
        assert (tmp_path / 'a' / name).read_bytes() == (tmp_path / 'b' / name).read_bytes()
    # Interrupted run: one shard missing. The re-run makes only that one, identically.
    original = (tmp_path / 'a' / shards[1]).read_bytes()
    (tmp_path / 'a' / shards[1]).unlink()
    manifest = generate(_small(tmp_path / 'a'))
    assert (tmp_path / 'a' / shards[1]).read_bytes() == original
    assert manifest['throughput']['samples_this_run'] == 3
    with pytest.raises(SystemExit):  # other settings in the same folder
        generate(_small(tmp_path / 'a', seed=1))
    # Another seed changes the data.
    generate(_small(tmp_path / 'c', seed=1))
    assert (tmp_path / 'c' / shards[0]).read_bytes() != (tmp_path / 'a' / shards[0]).read_bytes()

    on_disk = json.loads((tmp_path / 'a' / 'manifest.json').read_text())
    assert on_disk['samples'] == 6 and on_disk['splits']['train']['shards'] == shards
    samples = read_shard(tmp_path / 'a' / shards[0])
    assert len(samples) == 3
    s = samples[0]
    assert s.image.shape == (96, 96, 3) and s.hand_mask.any() and s.object_mask.any()
    assert s.depth[s.hand_mask].min() > 0.05 and s.n_points.shape == (256, 3)
    # Keypoints project to the hand: most fall on hand or object pixels (the rest: occlusion).
    kp = np.round(s.keypoints_2d).astype(int).clip(0, 95)
    on = (s.hand_mask | s.object_mask)[kp[:, 1], kp[:, 0]]
    assert on.mean() > 0.6
    # The true wrist frame puts the object's surface points at SDF ~ 0.
    w_query = normalized_to_wrist(s.n_points.astype(np.float64))
    nearest = np.linalg.norm(w_query[:, None] - s.w_surface[None], axis=2).min(1)
    assert np.all(np.abs(s.sdf) <= nearest + 1e-4)


def test_committed_fixture_reads_and_is_consistent():
    from pathlib import Path
    folder = Path(__file__).parents[1] / 'fixtures' / 'grasps_tiny'
    manifest = json.loads((folder / 'manifest.json').read_text())
    total = 0
    for split, entry in manifest['splits'].items():
        for name in entry['shards']:
            for s in read_shard(folder / name):
                total += 1
                assert str(s.object_id) in entry['objects']
                assert s.image.shape == s.hand_mask.shape + (3,) == s.depth.shape + (3,)
                assert s.n_points.shape == (len(s.sdf), 3) and np.abs(s.n_points).max() < 3
                assert (s.sdf < 0).any() and (s.sdf > 0).any()
    assert total == manifest['samples'] == 8
