import numpy as np
import pytest

from learning.replay import ReplayMemory, Transition, decode_heightmap, encode_heightmap


def _scene(rng):
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(0, 96, size=2)
    hm[r:r + 32, c:c + 11] = 0.035 + rng.normal(0, 2e-4, size=(32, 11))  # sensor noise
    return hm


def test_heightmap_codec_round_trip_to_a_tenth_of_a_mm():
    hm = _scene(np.random.default_rng(0))
    back = decode_heightmap(encode_heightmap(hm), 128)
    assert back.dtype == np.float32
    assert np.abs(back - hm).max() <= 0.5e-4 + 1e-7


def test_replay_is_compact_and_samples(tmp_path):
    rng = np.random.default_rng(1)
    memory = ReplayMemory(capacity=50)
    for i in range(60):
        hm = _scene(rng)
        memory.add(Transition(hm, 0, (i % 128, 3), i % 16, float(i % 2), _scene(rng), 1, True))
    assert len(memory) == 50  # a ring buffer of its capacity
    assert memory.bytes_per_transition() <= 40_000
    batch = memory.sample(8, rng)
    assert batch.heightmaps.shape == (8, 128, 128) and batch.pixels.shape == (8, 2)
    assert set(np.unique(batch.rewards)) <= {0.0, 1.0}


def test_relabel_last_changes_the_stored_reward():
    memory = ReplayMemory(capacity=4)
    hm = np.zeros((128, 128), np.float32)
    for i in range(6):
        memory.add(Transition(hm, 0, (0, 0), 0, 0.0, hm, 0, True))
    memory.relabel_last(1.0)
    rewards = memory.sample(64, np.random.default_rng(0)).rewards
    assert 0 < (rewards == 1.0).mean() < 1  # exactly one of the four is relabelled
    with pytest.raises(IndexError):
        ReplayMemory().relabel_last(1.0)
