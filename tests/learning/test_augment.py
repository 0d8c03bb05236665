"""The 8x augmentation of M-Norm-Aug: an augmented action is the same physical grasp on the
turned or mirrored scene, and agrees with what the C4 networks do under a turn."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from learning.agent import AgentConfig, ASRAgent
from learning.augment import (
    TRANSFORMS,
    augmented,
    transform_bins,
    transform_heightmaps,
    transform_pixels,
    transformed,
)
from learning.networks import NetConfig, QNetwork
from learning.replay import Batch
from robot.workspace import Workspace

BINS = 16


def bar(centre, angle, length=36, width=10, side=128):
    """A block whose long axis points along yaw `angle` (from x = row towards y = col)."""
    r, c = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    dr, dc = r - centre[0], c - centre[1]
    along = dr * math.cos(angle) + dc * math.sin(angle)
    across = -dr * math.sin(angle) + dc * math.cos(angle)
    return ((np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)).astype(np.float32) * 0.04


def centre_and_axis(hm):
    """The block's centroid (row, col) and long-axis yaw in [0, pi), from its moments."""
    rows, cols = np.nonzero(hm > 0.01)
    r0, c0 = rows.mean(), cols.mean()
    cov = np.cov(np.stack([rows - r0, cols - c0]))
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, np.argmax(evals)]
    return (r0, c0), math.atan2(major[1], major[0]) % math.pi


def angle_between(a, b):
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def test_an_augmented_grasp_is_the_same_physical_grasp():
    """The known best grasp closes the jaws across the block at its centre: yaw = axis +
    pi/2. After each turn and mirror the transformed (pixel, bin) must still be that."""
    ws = Workspace()
    alpha_bin = 3  # not 0 or 8: a mirror's sign error would otherwise go unseen
    hm = bar((40.5, 70.5), alpha_bin * math.pi / BINS)
    (r0, c0), axis = centre_and_axis(hm)
    pixel = np.array([[round(r0), round(c0)]])
    best = np.array([alpha_bin + BINS // 2])
    assert angle_between(ws.yaw_from_bin(int(best[0]), BINS) - axis, math.pi / 2) < 0.05
    naive_failures = 0
    for turns, mirrored in TRANSFORMS:
        turned = transform_heightmaps(hm, turns, mirrored)
        (r1, c1), axis1 = centre_and_axis(turned)
        p = transform_pixels(pixel, 128, turns, mirrored)[0]
        assert abs(p[0] - r1) <= 1 and abs(p[1] - c1) <= 1, (turns, mirrored)
        assert turned[p[0], p[1]] == hm[pixel[0, 0], pixel[0, 1]]
        b = int(transform_bins(best, BINS, turns, mirrored)[0])
        yaw = ws.yaw_from_bin(b, BINS)
        assert angle_between(yaw - axis1, math.pi / 2) < 0.05, (turns, mirrored, b)
        naive = ws.yaw_from_bin(int((best[0] + turns * BINS // 2) % BINS), BINS)  # no mirror
        naive_failures += angle_between(naive - axis1, math.pi / 2) > 0.1
    assert naive_failures == 4  # ignoring the mirror is wrong on exactly the mirrored four


def batch_of(rng, n=3, bins=BINS):
    hms = rng.uniform(0, 0.05, size=(n, 128, 128)).astype(np.float32)
    return Batch(
        heightmaps=hms,
        flags=np.arange(n, dtype=np.float32) % 2,
        pixels=rng.integers(0, 128, size=(n, 2)),
        action_bins=rng.integers(0, bins, size=n),
        rewards=rng.random(n).astype(np.float32),
        next_heightmaps=hms[::-1].copy(),
        next_flags=np.zeros(n, np.float32),
        dones=np.ones(n, np.float32),
        returns=np.array([np.nan, 0.5, 1.0], np.float32)[:n],
    )


def test_a_batch_in_its_eight_transforms():
    rng = np.random.default_rng(0)
    batch = batch_of(rng)
    aug = augmented(batch, BINS)
    n = len(batch.rewards)
    assert len(aug.rewards) == 8 * n and aug.heightmaps.shape == (8 * n, 128, 128)
    assert np.array_equal(aug.heightmaps[:n], batch.heightmaps)  # the identity first
    assert np.array_equal(aug.action_bins[:n], batch.action_bins)
    for t in range(8):
        part = slice(t * n, (t + 1) * n)
        for i in range(n):  # each pixel still holds the height it held
            r, c = aug.pixels[part][i]
            assert aug.heightmaps[part][i, r, c] == batch.heightmaps[i, *batch.pixels[i]]
        np.testing.assert_array_equal(aug.returns[part], batch.returns)
        assert np.array_equal(aug.flags[part], batch.flags)
    # each of the 8 is a different map, and the next states move with the states
    assert len({aug.heightmaps[t * n].tobytes() for t in range(8)}) == 8
    k, m = TRANSFORMS[5]
    np.testing.assert_array_equal(
        aug.next_heightmaps[5 * n], transform_heightmaps(batch.next_heightmaps[0], k, m)
    )
    planar = augmented(replace(batch, action_bins=np.array([0, 1, 1])), rotations=1)
    assert np.array_equal(planar.action_bins, np.tile([0, 1, 1], 8))  # levels: unchanged


def test_the_bins_of_a_turn_are_the_ones_the_c4_network_moves_its_values_to():
    """The C4 network is equivariant by construction: its Q at the turned (pixel, bin)
    equals its Q at the original. The augmentation's turns must agree with it."""
    net = QNetwork().eval()
    rng = np.random.default_rng(1)
    batch = batch_of(rng, n=2)
    aug = augmented(batch, BINS)
    with torch.no_grad():
        q2 = net.q2_values(
            torch.from_numpy(aug.heightmaps),
            torch.from_numpy(aug.flags),
            torch.from_numpy(aug.pixels),
        )
    rows = torch.arange(len(aug.rewards))
    chosen = q2[rows, torch.from_numpy(aug.action_bins)].view(8, 2)
    torch.testing.assert_close(chosen[:4], chosen[:1].expand(4, 2), atol=1e-5, rtol=1e-5)


def test_plain_networks_have_about_the_c4_networks_parameters_and_no_symmetry():
    def count(net):
        return sum(p.numel() for p in net.parameters())

    for rotations in (16, 1):
        equi = QNetwork(replace(NetConfig(), rotations=rotations))
        plain = QNetwork(replace(NetConfig(), rotations=rotations, equivariant=False))
        assert abs(count(plain) / count(equi) - 1) < 0.02
    torch.manual_seed(0)
    plain = QNetwork(replace(NetConfig(), equivariant=False)).eval()
    hm = torch.from_numpy(bar((40.5, 70.5), 0.3))[None]
    with torch.no_grad():
        q = plain.q1_map(hm, torch.zeros(1))
        q_turned = plain.q1_map(torch.rot90(hm, 1, (-2, -1)), torch.zeros(1))
    assert not torch.allclose(torch.rot90(q, 1, (-2, -1)), q_turned, atol=1e-4)


def test_each_sampled_transition_in_one_of_its_eight_transforms():
    """Sampling from Wang et al.'s buffer of eight copies, at the batch's own size."""
    rng = np.random.default_rng(4)
    batch = batch_of(rng)
    seen = set()
    for _ in range(40):
        out = transformed(batch, BINS, rng)
        assert out.heightmaps.shape == batch.heightmaps.shape
        for i in range(len(batch.rewards)):
            matches = [
                t
                for t, (k, m) in enumerate(TRANSFORMS)
                if np.array_equal(
                    out.heightmaps[i], transform_heightmaps(batch.heightmaps[i], k, m)
                )
            ]
            assert len(matches) == 1
            k, m = TRANSFORMS[matches[0]]
            np.testing.assert_array_equal(
                out.next_heightmaps[i], transform_heightmaps(batch.next_heightmaps[i], k, m)
            )
            assert np.array_equal(
                out.pixels[i], transform_pixels(batch.pixels[i : i + 1], 128, k, m)[0]
            )
            assert out.action_bins[i] == transform_bins(batch.action_bins[i : i + 1], BINS, k, m)[0]
            seen.add(matches[0])
        assert np.array_equal(out.rewards, batch.rewards) and np.array_equal(out.flags, batch.flags)
    assert seen == set(range(8))


@pytest.mark.parametrize("equivariant", [True, False])
def test_an_augmenting_agent_learns_from_transformed_batches(equivariant):
    config = AgentConfig(augment=True, net=replace(NetConfig(), equivariant=equivariant))
    agent = ASRAgent(config, seed=0)
    fed = []
    agent.net.q1.register_forward_pre_hook(lambda _, args: fed.append(args[0][:, 0].clone()))
    before = [p.detach().clone() for p in agent.net.parameters()]
    batch = batch_of(np.random.default_rng(2))
    losses = agent.update(batch)
    assert len(fed) == 1 and fed[0].shape[0] == 3  # the batch's size: no extra cost
    given = torch.from_numpy(batch.heightmaps) * config.net.height_scale
    assert not torch.equal(fed[0], given)  # some transition came turned or mirrored
    assert np.isfinite(losses["loss_q1"]) and np.isfinite(losses["loss_q2"])
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.net.parameters()))
    again = ASRAgent(config, seed=0)  # the draws are the agent's own, kept in its state
    again.load_state_dict(agent.state_dict())
    assert again.augment_rng.bit_generator.state == agent.augment_rng.bit_generator.state


def test_a_6dof_grasp_s_tilts_turn_and_mirror_with_the_scene():
    """Every transform of (psi, phi, theta) is the same physical grasp as the transformed
    tool: R' = A R under a turn A, M R M under the mirror y -> -y, up to the jaws' half turn
    about their own axis (which the wrap of psi into [0, pi) writes as -phi, -theta)."""
    from learning.augment import transform_pose_bins
    from learning.six_dof import SixDofConfig
    from robot.types import tool_rotation

    six, rotations = SixDofConfig(), 16
    mirror, quarter = np.diag([1.0, -1.0, 1.0]), np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    half = np.diag([-1.0, -1.0, 1.0])  # Rz(pi): the jaws look the same
    rng = np.random.default_rng(0)

    def tool(psi, bins):
        return tool_rotation(psi * np.pi / rotations, six.tilt_rad(bins[1]), six.tilt_rad(bins[2]))

    flipped = 0
    for _ in range(50):
        psi = rng.integers(rotations, size=1)
        bins = np.array([[rng.integers(36), rng.integers(16), rng.integers(16)]])
        r = tool(psi[0], bins[0])
        for k, m in TRANSFORMS:
            want = np.linalg.matrix_power(quarter, k) @ (mirror @ r @ mirror if m else r)
            psi2 = transform_bins(psi, rotations, k, m)
            bins2 = transform_pose_bins(bins, psi, rotations, 16, k, m)
            got = tool(psi2[0], bins2[0])
            assert np.allclose(got, want) or np.allclose(got @ half, want)
            assert bins2[0, 0] == bins[0, 0]  # the height stays
            flipped += not np.array_equal(bins2[0, 1:], bins[0, 1:])
    assert flipped > 100  # the tilts did change where they had to
