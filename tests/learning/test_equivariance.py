"""Exact C4 equivariance: a 90-degree turn of the heightmap turns the Q1 map by 90 degrees
and shifts the 16 Q2 bins by 8 (half a turn of [0, pi)), untrained and trained."""

import numpy as np
import pytest
import torch

from learning.agent import AgentConfig, ASRAgent
from learning.c4 import GroupConv, LiftConv, rotate_regular
from learning.masks.action_masks import MaskConfig
from learning.networks import QNetwork
from learning.replay import Batch

TOL = 1e-5


def _turn_pixel(pixels, k, n=128):
    r, c = pixels[:, 0], pixels[:, 1]
    for _ in range(k):  # torch.rot90 by +90 degrees maps (r, c) -> (n - 1 - c, r)
        r, c = n - 1 - c, r
    return torch.stack([r, c], 1)


def _random_scene(seed, b=3):
    g = torch.Generator().manual_seed(seed)
    hm = torch.zeros(b, 128, 128)
    for i in range(b):  # a few boxes of random heights
        for _ in range(3):
            r, c = torch.randint(5, 110, (2,), generator=g)
            hm[i, r : r + 12, c : c + 30] = torch.rand(1, generator=g) * 0.08
    return hm


def test_layers_are_equivariant():
    torch.manual_seed(0)
    x = torch.randn(2, 3, 16, 16)
    lift, conv = LiftConv(3, 5), GroupConv(5, 4)
    y = conv(lift(x))
    for k in (1, 2, 3):
        yk = conv(lift(torch.rot90(x, k, dims=(-2, -1))))
        assert torch.allclose(yk, rotate_regular(y, k), atol=TOL)
    # and not trivially: the four rotation channels differ
    assert (y.view(2, 4, 4, 16, 16).std(2) > 1e-3).any()


def _check_network(net, hm, flags, pixels):
    with torch.no_grad():
        q1 = net.q1_map(hm, flags)
        q2 = net.q2_values(hm, flags, pixels)
        for k in (1, 2, 3):
            hk = torch.rot90(hm, k, dims=(-2, -1))
            q1k = net.q1_map(hk, flags)
            assert torch.allclose(q1k, torch.rot90(q1, k, dims=(-2, -1)), atol=TOL)
            q2k = net.q2_values(hk, flags, _turn_pixel(pixels, k))
            assert torch.allclose(q2k, torch.roll(q2, 8 * k, dims=1), atol=TOL)
    # the outputs are not constant (an invariant-by-collapse net would pass trivially)
    assert q1.std() > 1e-4 and q2.std(1).max() > 1e-4
    # and a turn is not a no-op on this input
    assert not torch.allclose(q1, torch.rot90(q1, 1, dims=(-2, -1)), atol=1e-3)


def test_q_networks_equivariant_at_random_init():
    torch.manual_seed(1)
    hm = _random_scene(0)
    pixels = torch.tensor([[20, 30], [64, 64], [100, 7]])
    _check_network(QNetwork(), hm, torch.tensor([0.0, 1.0, 0.0]), pixels)


@pytest.mark.slow
def test_q_networks_equivariant_after_training():
    agent = ASRAgent(AgentConfig(lr=1e-3), seed=2)
    rng = np.random.default_rng(0)
    hm = _random_scene(1, b=8).numpy()
    for _ in range(15):
        pixels = rng.integers(0, 128, size=(8, 2))
        batch = Batch(
            hm,
            np.zeros(8, np.float32),
            pixels,
            rng.integers(0, 16, size=8),
            rng.random(8).astype(np.float32),
            hm,
            np.zeros(8, np.float32),
            np.ones(8, np.float32),
        )
        agent.update(batch)
    before = QNetwork()
    assert any(
        not torch.equal(a, b)
        for a, b in zip(agent.net.state_dict().values(), before.state_dict().values())
    )
    _check_network(
        agent.net,
        torch.from_numpy(hm[:3]),
        torch.zeros(3),
        torch.tensor([[10, 120], [64, 64], [90, 33]]),
    )


def _bar(angle, centre=(64.0, 64.0), length=30.0, width=9.0):
    """A bar of pixels whose centres lie within the rectangle at `angle` in (row, col)."""
    r, c = torch.meshgrid(torch.arange(128.0), torch.arange(128.0), indexing="ij")
    dr, dc = r - centre[0], c - centre[1]
    along = dr * torch.cos(torch.tensor(angle)) + dc * torch.sin(torch.tensor(angle))
    across = -dr * torch.sin(torch.tensor(angle)) + dc * torch.cos(torch.tensor(angle))
    return ((along.abs() <= length / 2) & (across.abs() <= width / 2)).float() * 0.03


@pytest.mark.parametrize("j", [1, 3, 6])
def test_sub_rotation_crop_j_sees_the_scene_in_the_frame_of_yaw_j(j):
    """Bin j means yaw j*pi/16: the crop for sub-rotation j of a bar turned by j*pi/16 looks
    like crop 0 of the unturned bar, and like no other sub-rotation does."""
    net = QNetwork()
    centre = torch.tensor([[64, 64]])
    reference = net.crops(_bar(0.0).unsqueeze(0), centre)[0, 0]
    crops = net.crops(_bar(j * np.pi / 16).unsqueeze(0), centre)[:, 0]
    errors = [(c - reference).abs().mean().item() for c in crops]
    assert int(np.argmin(errors)) == j
    assert errors[j] < 0.25 * sorted(errors)[1]


@pytest.mark.slow
def test_supporting_networks_stay_equivariant_after_dqn_training():
    """Both supporting variants: planar (Pre-Push -> Push, Q1 only) and grasping
    (Pick -> Place, Q1 + Q2), trained with a target network (gamma > 0)."""
    from dataclasses import replace

    from learning.networks import NetConfig

    rng = np.random.default_rng(3)
    hm = _random_scene(4, b=8).numpy()
    for rotations, border, radial in ((1, 8, False), (1, 8, True), (16, 0, False), (16, 8, True)):
        config = AgentConfig(
            lr=1e-3,
            gamma=0.9,
            target_update_steps=3,
            masks=MaskConfig(flag_masks=("near-objects", "all")),
            net=replace(NetConfig(), rotations=rotations, border_px=border, radial_plane=radial),
        )
        agent = ASRAgent(config, seed=5)
        for _ in range(8):
            batch = Batch(
                hm,
                rng.integers(0, 2, 8).astype(np.float32),
                rng.integers(0, 128, (8, 2)),
                rng.integers(0, rotations, 8),
                rng.normal(0, 0.3, 8).astype(np.float32),
                hm[::-1].copy(),
                rng.integers(0, 2, 8).astype(np.float32),
                rng.integers(0, 2, 8).astype(np.float32),
            )
            agent.update(batch)
        x, flags = torch.from_numpy(hm[:2]), torch.tensor([0.0, 1.0])
        with torch.no_grad():
            q1 = agent.net.q1_map(x, flags)
            for k in (1, 2, 3):
                q1k = agent.net.q1_map(torch.rot90(x, k, dims=(-2, -1)), flags)
                assert torch.allclose(q1k, torch.rot90(q1, k, dims=(-2, -1)), atol=TOL)
        if rotations == 16:
            _check_network(agent.net, x, flags, torch.tensor([[30, 40], [70, 90]]))
        else:
            assert agent.net.q2 is None and agent.target is not None


def test_the_radial_plane_is_the_distance_from_the_heightmap_s_centre():
    from learning.networks import NetConfig

    for border in (0, 8):
        net = QNetwork(NetConfig(rotations=1, radial_plane=True, border_px=border))
        hm = torch.zeros(1, 128 + 2 * border, 128 + 2 * border)
        radius = net._input(hm, torch.zeros(1), 128)[0, 2]
        c = border + 63  # pixel (63, 63) is half a pixel from the centre of the 128 x 128 map
        assert radius[c, c].item() == pytest.approx(np.hypot(0.5, 0.5) / 64)
        assert radius[c, border].item() == pytest.approx(np.hypot(0.5, 63.5) / 64)  # the edge
        assert torch.equal(radius, torch.rot90(radius, 1))


@pytest.mark.slow
def test_a_planar_network_with_levels_keeps_each_level_equivariant_after_training():
    """Targeted-Pick's supporting net: two Q1 channels (push, skim), each an invariant
    field, trained on both levels' transitions."""
    from dataclasses import replace

    from learning.networks import NetConfig

    config = AgentConfig(
        lr=1e-3,
        gamma=0.9,
        target_update_steps=3,
        masks=MaskConfig(flag_masks=("near-objects", "all"), level_heights_m=(0.01, 0.043)),
        net=replace(NetConfig(), rotations=1, border_px=8, radial_plane=True, levels=2),
    )
    agent = ASRAgent(config, seed=6)
    rng = np.random.default_rng(7)
    hm = _random_scene(5, b=8).numpy()
    before = [p.clone() for p in agent.net.parameters()]
    for _ in range(8):
        batch = Batch(
            hm,
            rng.integers(0, 2, 8).astype(np.float32),
            rng.integers(0, 128, (8, 2)),
            rng.integers(0, 2, 8),
            rng.normal(0, 0.3, 8).astype(np.float32),
            hm[::-1].copy(),
            rng.integers(0, 2, 8).astype(np.float32),
            np.zeros(8, np.float32),
        )
        agent.update(batch)
    assert any(not torch.equal(a, b) for a, b in zip(agent.net.parameters(), before))
    x, flags = torch.from_numpy(hm[:2]), torch.tensor([0.0, 1.0])
    with torch.no_grad():
        q = agent.net.q1_levels(x, flags)
        assert q.shape == (2, 2, 128, 128)
        assert not torch.allclose(q[:, 0], q[:, 1], atol=1e-4)  # two different maps
        for k in (1, 2, 3):
            qk = agent.net.q1_levels(torch.rot90(x, k, dims=(-2, -1)), flags)
            assert torch.allclose(qk, torch.rot90(q, k, dims=(-2, -1)), atol=TOL)


def test_levels_are_for_planar_policies_only():
    from dataclasses import replace

    from learning.networks import NetConfig

    with pytest.raises(ValueError, match="planar"):
        QNetwork(replace(NetConfig(), rotations=16, levels=2))
