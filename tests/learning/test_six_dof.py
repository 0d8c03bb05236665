"""Drag-Pick's 6-DOF ASR heads (learning.six_dof): Q3 over z and Q4 / Q5 over the tilts,
on the crop aligned by (x, y, psi); exact under the heightmap's 90-degree turns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from learning.agent import AgentConfig, ASRAgent
from learning.networks import NetConfig, QNetwork
from learning.replay import ReplayMemory, Transition
from learning.six_dof import SixDofConfig, occupancy_views
from robot.types import tool_rotation

TOL = 1e-5
SIX = SixDofConfig()


def _scene(seed: int) -> torch.Tensor:
    """A heightmap with blocks of different heights, so that no crop is symmetric."""
    g = torch.Generator().manual_seed(seed)
    hm = torch.rand(1, 128, 128, generator=g) * 0.004
    for r, c, h in ((40, 50, 0.04), (52, 66, 0.07), (80, 30, 0.02)):
        hm[0, r : r + 12, c : c + 18] = h
    return hm


def _turned(hm: torch.Tensor, pixel: tuple[int, int], k: int) -> tuple[torch.Tensor, list]:
    """The heightmap turned k quarter turns (np.rot90: (row, col) -> (W-1-col, row)), and
    the pixel where the same point lies."""
    row, col = pixel
    for _ in range(k):
        row, col = 127 - col, row
    return torch.rot90(hm, k, dims=(-2, -1)), [[row, col]]


def _trained_net(seed: int = 0) -> QNetwork:
    """A 6-DOF network after a few updates, so no head is at its symmetric initialisation."""
    agent = ASRAgent(AgentConfig(net=NetConfig(six_dof=SIX), lr=1e-3), seed=seed)
    memory = ReplayMemory()
    rng = np.random.default_rng(seed)
    hm = _scene(seed)[0].numpy()
    for _ in range(16):
        memory.add(
            Transition(
                hm,
                0,
                (int(rng.integers(40, 90)), int(rng.integers(30, 80))),
                int(rng.integers(16)),
                float(rng.random() < 0.5),
                hm,
                0,
                True,
                pose_bins=tuple(int(v) for v in rng.integers(0, (36, 16, 16))),
            )
        )
    for _ in range(5):
        losses = agent.update(memory.sample(8, rng))
    assert {"loss_q3", "loss_q4", "loss_q5"} <= set(losses)
    return agent.net.eval()


@pytest.mark.parametrize("trained", [False, True])
def test_q3_to_q5_see_the_same_aligned_crop_whatever_the_heightmap_s_turn(trained):
    """Turning the heightmap by k x 90 degrees and the grasp with it (pixel moved, psi's bin
    + 8k) gives the same Q3-Q5; where psi passes pi the grasp is written as its half turn
    (psi - pi, -phi, -theta) and Q4 / Q5 come out with their bins reversed."""
    torch.manual_seed(1)
    net = _trained_net() if trained else QNetwork(NetConfig(six_dof=SIX)).eval()
    hm, pixel = _scene(3), (52, 66)
    at = torch.tensor([pixel])
    with torch.no_grad():
        for psi in (0, 3, 7, 8, 12, 15):
            bins = torch.tensor([psi])
            q3 = net.z_values(hm, at, bins)
            q4, q5 = net.tilt_values(hm, at, bins, torch.tensor([9]))
            assert not torch.allclose(q4, q4.flip(-1), atol=1e-4)  # the test can fail
            for k in (1, 2, 3):
                turned, px = _turned(hm, pixel, k)
                psi_k = psi + 8 * k
                wraps = (psi_k // 16) % 2
                bins_k = torch.tensor([psi_k % 16])
                assert torch.allclose(net.z_values(turned, torch.tensor(px), bins_k), q3, atol=TOL)
                q4k, q5k = net.tilt_values(turned, torch.tensor(px), bins_k, torch.tensor([9]))
                if wraps:
                    q4k, q5k = q4k.flip(-1), q5k.flip(-1)
                assert torch.allclose(q4k, q4, atol=TOL) and torch.allclose(q5k, q5, atol=TOL)


def test_q1_and_q2_of_the_6dof_network_stay_equivariant():
    net = _trained_net(seed=2)
    hm, flags = _scene(5), torch.zeros(1)
    with torch.no_grad():
        q1 = net.q1_map(hm, flags)
        q2 = net.q2_values(hm, flags, torch.tensor([[52, 66]]))
        for k in (1, 2, 3):
            turned, px = _turned(hm, (52, 66), k)
            assert torch.allclose(net.q1_map(turned, flags), torch.rot90(q1, k, (-2, -1)), atol=TOL)
            q2k = net.q2_values(turned, flags, torch.tensor(px))
            assert torch.allclose(q2k, torch.roll(q2, 8 * k, dims=1), atol=TOL)


def test_the_aligned_crop_is_turned_by_psi():
    """Crop k's columns run along the jaws' closing axis at psi_k: a bar along that axis
    appears as a row of the crop, whatever k."""
    net = QNetwork(NetConfig(six_dof=SIX))
    for k in range(16):
        axis = tool_rotation(k * math.pi / 16)[:2, 1]  # the closing axis in (x, y) = (row, col)
        hm = torch.zeros(1, 128, 128)
        for t in np.linspace(-15, 15, 121):
            hm[0, int(round(64 + t * axis[0])), int(round(64 + t * axis[1]))] = 0.05
        crop = net.aligned_crops(hm, torch.tensor([[64, 64]]), torch.tensor([k]))[0, 0]
        centre_row, centre_col = crop[18:22].sum(), crop[:, 18:22].sum()
        assert centre_row > 3 * centre_col


def test_occupancy_views_show_a_block_in_the_layers_below_its_top():
    """A 2 cm block under the crop's centre, seen at z = 1 cm: occupied in the layers up to
    2 cm (1 cm above z), over the block's columns, empty above."""
    crop = torch.zeros(1, 1, 40, 40)
    crop[0, 0, 10:30, 14:26] = 0.02
    rows, cols = occupancy_views(crop, torch.tensor([0.01]), 32, 0.4 / 128)
    heights = 0.01 + (torch.arange(32) - 15.5) * 0.4 / 128
    below = heights <= 0.02
    # along the rows: 20 of 40 rows are block, over columns 14-25; elsewhere only the table
    assert torch.allclose(rows[0, 0][below & (heights > 0)][:, 14:26], torch.tensor(0.5))
    assert (rows[0, 0][~below] == 0).all() and (cols[0, 0][~below] == 0).all()
    assert torch.allclose(cols[0, 0][below & (heights > 0)][:, 10:30], torch.tensor(12 / 40))
    assert (rows[0, 0][heights <= 0] == 1).all()  # the table under everything


def test_the_z_mask_offers_heights_at_or_below_the_grasp_s_top():
    agent = ASRAgent(AgentConfig(net=NetConfig(six_dof=SIX)), seed=0)
    hm = np.zeros((128, 128), np.float32)
    hm[60:70, 60:70] = 0.05
    allowed = agent.masks.z_mask(hm, (64, 64), SIX.z_centres())
    assert (SIX.z_centres()[allowed] <= 0.05).all() and allowed.sum() == 6
    zeros = np.zeros((128, 128), np.float32)
    assert agent.masks.z_mask(zeros, (64, 64), SIX.z_centres()).nonzero()[0].tolist() == [0]
    d = agent.act(hm, 0, epsilon=1.0)
    assert d.q3 is not None and d.q3.shape == (36,) and d.q4.shape == d.q5.shape == (16,)
    assert SIX.z_m(d.z_bin) <= 0.05


def test_the_heads_explore_at_a_greedy_pixel_on_their_own_draw():
    """A random pixel seldom lands on an object, so the 6-DOF heads also explore where the
    policy's pixel is greedy (about epsilon of the time), and never greedily."""
    agent = ASRAgent(AgentConfig(net=NetConfig(six_dof=SIX)), seed=0)
    hm = np.zeros((128, 128), np.float32)
    hm[60:70, 60:70] = 0.05

    def off_argmax(d) -> bool:
        best = (
            int(
                np.argmax(np.where(agent.masks.z_mask(hm, d.pixel, SIX.z_centres()), d.q3, -np.inf))
            ),
            int(np.argmax(d.q4)),
            int(np.argmax(d.q5)),
        )
        return (d.z_bin, d.phi_bin, d.theta_bin) != best

    greedy = [d for d in (agent.act(hm, 0, epsilon=0.5) for _ in range(120)) if not d.explored]
    explored_heads = sum(off_argmax(d) for d in greedy)
    assert 0.25 * len(greedy) < explored_heads < 0.75 * len(greedy), (explored_heads, len(greedy))
    assert not any(off_argmax(agent.act(hm, 0, epsilon=0.0)) for _ in range(20))


def test_tilt_bins_are_symmetric_about_vertical():
    tilts = np.array([SIX.tilt_rad(k) for k in range(16)])
    assert np.allclose(tilts, -tilts[::-1]) and 0.0 not in tilts
    assert np.isclose(tilts.max(), math.pi / 6 - math.pi / 6 / 16)


@pytest.mark.slow
def test_q3_learns_the_height_that_holds():
    """Rewarded at one z bin and not at others, Q3's best bin on that crop becomes it
    (through the agent's update; Q1 and Q2 kept narrow, as they are not what is tested)."""
    narrow = NetConfig(widths=(2, 2, 2, 2, 2), crop_widths=(2, 2, 2, 2), six_dof=SIX)
    agent = ASRAgent(AgentConfig(net=narrow, lr=5e-3), seed=0)
    hm = _scene(0)[0].numpy()
    memory = ReplayMemory()
    for z in range(0, 12):
        memory.add(Transition(hm, 0, (52, 66), 4, float(z == 3), hm, 0, True, pose_bins=(z, 7, 8)))
    rng = np.random.default_rng(0)
    for _ in range(80):
        agent.update(memory.sample(12, rng))
    with torch.no_grad():
        q3 = agent.net.z_values(
            torch.from_numpy(hm)[None], torch.tensor([[52, 66]]), torch.tensor([4])
        )[0]
    assert int(q3[:12].argmax()) == 3
