"""The RGB-D sensor model: noise growing with distance squared, edges, thin parts, dropouts."""
import numpy as np
import pytest

from ihoi_core.data.depth_sensor import DepthSensorConfig, simulate_depth


def test_noise_grows_with_the_square_of_the_distance():
    config = DepthSensorConfig(unit_m=0.0, dropout=0.0)
    assert config.noise_sigma_m(0.5) == pytest.approx(0.0015, abs=2e-4)  # D435: 1-2 mm at 0.5 m
    rms = []
    for z in (0.5, 1.0):
        flat = np.full((200, 200), z, np.float32)
        read = simulate_depth(flat, np.random.default_rng(0), config)
        rms.append(np.sqrt(np.mean((read[read > 0] - z) ** 2)))
    assert rms[0] == pytest.approx(config.noise_sigma_m(0.5), rel=0.05)
    assert rms[1] / rms[0] == pytest.approx(4.0, rel=0.08)
    doubled = simulate_depth(np.full((200, 200), 0.5, np.float32), np.random.default_rng(0),
                             config.scaled(noise_scale=2.0))
    assert np.std(doubled[doubled > 0] - 0.5) == pytest.approx(2 * rms[0], rel=0.05)


def test_edges_thin_structures_and_dropouts_lose_their_readings():
    depth = np.full((60, 60), 1.0, np.float32)
    depth[10:50, 10:30] = 0.5  # a block in front of a wall
    depth[10:50, 40:42] = 0.5  # a 2-pixel-wide stick
    read = simulate_depth(depth, np.random.default_rng(1), DepthSensorConfig(dropout=0.1))
    assert (read[10:50, 40:42] == 0).all()  # thinner than the matching window
    assert (read[20:40, 29:31] == 0).all()  # the block's right edge
    assert (read[20:40, 15:25] > 0).mean() == pytest.approx(0.9, abs=0.06)  # 10% dropouts
    clean = simulate_depth(depth, np.random.default_rng(1), DepthSensorConfig(dropout=0.0))
    assert (clean[20:40, 15:25] > 0).all()
    assert (simulate_depth(np.zeros((8, 8), np.float32), np.random.default_rng(0)) == 0).all()


def test_preview_shows_the_depth():
    from pathlib import Path

    from ihoi_core.data.format import read_shard
    from ihoi_core.data.preview import depth_tiles
    sample = read_shard(sorted(Path('test/fixtures/grasps_tiny').glob('shard_*.npz'))[0])[0]
    tiles = depth_tiles(sample)
    h, w = sample.depth.shape
    assert tiles.shape == (h, 2 * w, 3)
    assert (tiles[:, :w][sample.depth <= 0] == 0).all() and tiles[:, :w].any()
