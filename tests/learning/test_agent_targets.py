"""The supporting agent's DQN targets: bootstrapped, or a finished episode's return."""

from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from learning.agent import AgentConfig, ASRAgent
from learning.masks.action_masks import MaskConfig
from learning.networks import NetConfig
from learning.replay import Batch


def _batch(returns):
    rng = np.random.default_rng(0)
    hm = np.zeros((4, 128, 128), np.float32)
    hm[:, 50:60, 40:72] = 0.035
    return Batch(
        hm,
        np.zeros(4, np.float32),
        rng.integers(0, 128, (4, 2)),
        np.zeros(4, np.int64),
        np.zeros(4, np.float32),
        hm,
        np.ones(4, np.float32),
        np.zeros(4, np.float32),
        None if returns is None else np.asarray(returns, np.float32),
    )


def _agent(return_target):
    config = AgentConfig(
        gamma=0.9,
        return_target=return_target,
        masks=MaskConfig(flag_masks=("near-objects", "all")),
        net=NetConfig(rotations=1),
    )
    return ASRAgent(config, seed=0)


def test_a_finished_episode_s_return_is_the_target_without_the_target_network(monkeypatch):
    agent = _agent(True)
    batch = _batch([0.45, 0.0, 0.54, 0.45])
    monkeypatch.setattr(agent, "_next_value", lambda b: pytest.fail("bootstrapped"))
    with torch.no_grad():
        q = agent.net.q1_map(torch.from_numpy(batch.heightmaps), torch.zeros(4))
        q = q[torch.arange(4), batch.pixels[:, 0], batch.pixels[:, 1]]
    expected = F.huber_loss(q, torch.tensor([0.45, 0.0, 0.54, 0.45])).item()
    assert agent.update(batch)["loss_q1"] == pytest.approx(expected, rel=1e-5)


def test_unfinished_episodes_and_plain_dqn_bootstrap(monkeypatch):
    for agent, batch in (
        (_agent(True), _batch([0.45, np.nan, 0.5, 0.1])),
        (_agent(False), _batch([0.45, 0.0, 0.5, 0.1])),
        (_agent(True), _batch(None)),
    ):
        calls = []
        real = agent._next_value
        monkeypatch.setattr(
            agent, "_next_value", lambda b, real=real, calls=calls: calls.append(1) or real(b)
        )
        agent.update(batch)
        assert calls == [1]


def _level_agent():
    config = AgentConfig(
        gamma=0.9,
        return_target=True,
        masks=MaskConfig(flag_masks=("near-objects", "all"), level_heights_m=(0.01, 0.043)),
        net=NetConfig(rotations=1, levels=2),
    )
    return ASRAgent(config, seed=0)


def test_a_transition_trains_the_level_it_chose():
    """The loss is on Q1 of the stored level (action_bin) at the stored pixel."""
    agent = _level_agent()
    levels = np.array([1, 0, 1, 1])
    batch = replace(_batch([0.45, 0.0, 0.54, 0.45]), action_bins=levels)
    with torch.no_grad():
        q = agent.net.q1_levels(torch.from_numpy(batch.heightmaps), torch.zeros(4))
        q = q[torch.arange(4), torch.from_numpy(levels), batch.pixels[:, 0], batch.pixels[:, 1]]
    expected = F.huber_loss(q, torch.tensor([0.45, 0.0, 0.54, 0.45])).item()
    assert agent.update(batch)["loss_q1"] == pytest.approx(expected, rel=1e-5)


def test_bootstrapping_takes_the_best_allowed_level_and_pixel():
    """A failed pre-push (next flag 0) bootstraps from both levels' masked maps; a pre-push
    that left the fingers down (next flag 1) from the push's one map."""
    agent = _level_agent()
    batch = _batch(None)
    nxt_hm = batch.next_heightmaps.copy()
    nxt_hm[:, 50:55, 50:60] = 0.07  # something on the block: a skim can start beside it
    flags = np.array([0, 1, 0, 1], np.float32)
    batch = replace(batch, next_heightmaps=nxt_hm, next_flags=flags)
    assert agent.masks.level_masks(nxt_hm[0], 0)[1].any()
    nxt = agent._next_value(batch)
    with torch.no_grad():
        q = agent.target.q1_levels(torch.from_numpy(nxt_hm), torch.from_numpy(flags)).numpy()
    for i, f in enumerate(flags):
        masks = agent.masks.level_masks(nxt_hm[i], f)
        assert len(masks) == (2 if f == 0 else 1)
        best = np.where(masks, q[i, : len(masks)], -np.inf).max()
        assert nxt[i].item() == pytest.approx(float(best), rel=1e-5)
