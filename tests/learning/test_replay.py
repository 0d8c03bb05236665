import numpy as np
import pytest

from learning.replay import ReplayMemory, Transition, decode_heightmap, encode_heightmap


def _scene(rng):
    hm = np.zeros((128, 128), np.float32)
    r, c = rng.integers(0, 96, size=2)
    hm[r : r + 32, c : c + 11] = 0.035 + rng.normal(0, 2e-4, size=(32, 11))  # sensor noise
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
    for _ in range(6):
        memory.add(Transition(hm, 0, (0, 0), 0, 0.0, hm, 0, True))
    memory.relabel_last(1.0)
    rewards = memory.sample(64, np.random.default_rng(0)).rewards
    assert 0 < (rewards == 1.0).mean() < 1  # exactly one of the four is relabelled
    with pytest.raises(IndexError):
        ReplayMemory().relabel_last(1.0)


def _episode(memory, rng, rewards, finished=True):
    """A supporting episode: pre-primitives (flag 0 -> 1) then the act; `rewards` per step."""
    hm = _scene(rng)
    for k, r in enumerate(rewards):
        last = k == len(rewards) - 1
        nxt = _scene(rng)
        flag = 0 if k == 0 else 1
        memory.add(Transition(hm, flag, (k, k), 0, r, nxt, 0 if last else 1, last and finished))
        hm = nxt


def test_episode_returns_discount_to_the_episode_end_and_wait_for_it():
    rng = np.random.default_rng(2)
    memory = ReplayMemory(capacity=100)
    _episode(memory, rng, [0.0, 0.5])  # pre-push -> push
    _episode(memory, rng, [0.1, 0.0, 0.6])  # a retried pre-primitive, then the act
    _episode(memory, rng, [0.0], finished=False)  # a pre-push whose push has not come yet
    got = [memory.episode_return(i, 0.9) for i in range(6)]
    assert np.allclose(got[:5], [0.45, 0.5, 0.1 + 0.9 * 0.0 + 0.81 * 0.6, 0.54, 0.6])
    assert np.isnan(got[5])
    memory.set_reward(1, 0.55)  # the main pick's bonus lands on the push later
    assert memory.episode_return(0, 0.9) == pytest.approx(0.495)
    # a resumed session starts a new episode: the next transition does not follow this one
    _episode(memory, rng, [0.7])
    assert np.isnan(memory.episode_return(5, 0.9))
    batch = memory.sample(64, np.random.default_rng(0), return_gamma=0.9)
    assert batch.returns.shape == (64,) and np.isnan(batch.returns).any()
    assert memory.sample(4, np.random.default_rng(0)).returns is None


def test_episode_returns_across_the_ring_buffer_wrap():
    rng = np.random.default_rng(3)
    memory = ReplayMemory(capacity=5)
    for r in (0.1, 0.2, 0.3, 0.4):
        _episode(memory, rng, [0.0, r])  # 8 transitions: indices 3..7 are kept
    batch = memory.sample(200, np.random.default_rng(1), return_gamma=0.5)
    # kept: the push of episode 2 (0.2), episode 3 (0.15, 0.3), episode 4 (0.2, 0.4)
    assert np.allclose(np.unique(batch.returns), [0.15, 0.2, 0.3, 0.4])
    _episode(memory, rng, [0.0], finished=False)  # index 8, at position 3: not finished
    batch = memory.sample(200, np.random.default_rng(1), return_gamma=0.5)
    known = batch.returns[~np.isnan(batch.returns)]
    assert np.allclose(np.unique(known), [0.15, 0.2, 0.3, 0.4]) and len(known) < 200
    assert np.isnan(memory.episode_return(8, 0.5))
    assert memory.episode_return(4, 0.5) == pytest.approx(0.15)  # rewards kept as float32


def test_items_come_oldest_first_also_once_the_ring_has_wrapped():
    hm = np.zeros((128, 128), np.float32)
    memory = ReplayMemory(capacity=4)
    for i in range(6):  # 0 and 1 are overwritten by 4 and 5
        memory.add(Transition(hm, 0, (i, 0), 0, float(i), hm, 0, True))
    assert [item.reward for item in memory.items()] == [2.0, 3.0, 4.0, 5.0]
