"""The ASR DQN agent: epsilon-greedy (x, y) from Q1, then psi from Q2; Huber loss on both.

Readable top to bottom, CleanRL style: hyper-parameters in one dataclass, the update rule in
`update`. With gamma = 0 (the main policy's bandit setting: the episode ends after each
pick) the target is the reward and no target network is needed.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np
import torch
import torch.nn.functional as F

from learning.augment import transformed
from learning.device import to_cpu
from learning.masks.action_masks import ActionMasks, MaskConfig
from learning.networks import NetConfig, QNetwork
from learning.replay import Batch


@dataclass(frozen=True)
class AgentConfig:
    lr: float = 1e-4
    batch_size: int = 8
    gamma: float = 0.0  # 0: bandit main policy; 0.9-0.95 for the multi-step supporting one
    target_update_steps: int = 100
    huber_delta: float = 1.0
    # Targets of a finished episode's transitions are its discounted return (Monte Carlo),
    # not r + gamma max Q_target(s'); unfinished ones bootstrap. See app/tasks.SUPPORT_AGENT.
    return_target: bool = False
    # Where it may act: the task's choice of mask rules (learning.masks)
    masks: MaskConfig = field(default_factory=MaskConfig)
    # Each sampled transition in one of its 8 turns and mirrors (learning.augment): the
    # non-equivariant baselines' substitute for the symmetry built into the C4 networks.
    augment: bool = False
    net: NetConfig = field(default_factory=NetConfig)

    def __post_init__(self) -> None:
        if self.net.levels != self.masks.levels:
            raise ValueError(
                f"net.levels is {self.net.levels} but there are "
                f"{len(self.masks.level_heights_m)} level heights"
            )


@dataclass(frozen=True)
class Decision:
    """What the agent chose, with the maps the console shows."""

    pixel: tuple[int, int]
    rotation_bin: int  # psi's bin (0 for a planar policy)
    q1_map: np.ndarray  # [H, W] float32 (of the chosen level)
    q2: np.ndarray  # [rotations] float32 at the chosen pixel
    value: float  # max of Q1 over the allowed pixels: the policy's confidence V(s)
    explored: bool
    level: int = 0  # a planar policy's pre-primitive level (AgentConfig.level_heights_m)
    # a 6-DOF grasp's bins (learning.six_dof) and the Q3-Q5 values they were chosen from
    z_bin: int = 0
    phi_bin: int = 0
    theta_bin: int = 0
    q3: np.ndarray | None = None
    q4: np.ndarray | None = None
    q5: np.ndarray | None = None

    @property
    def action_bin(self) -> int:
        """The discrete part of the action that learning indexes: psi's bin or the level."""
        return self.level or self.rotation_bin

    @property
    def pose_bins(self) -> tuple[int, int, int]:
        return self.z_bin, self.phi_bin, self.theta_bin


class ASRAgent:
    def __init__(
        self,
        config: AgentConfig = AgentConfig(),
        seed: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        """`device`: where the networks and batches live (learning.device.resolve_device).
        The weights are drawn on the CPU first, so a seed gives the same network anywhere."""
        self.config = config
        self.device = torch.device(device)
        torch.manual_seed(seed)
        self.net = QNetwork(config.net).to(self.device)
        self.target = QNetwork(config.net).to(self.device) if config.gamma > 0 else None
        if self.target is not None:
            self.target.load_state_dict(self.net.state_dict())
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=config.lr)
        self.rng = np.random.default_rng(seed)
        self.augment_rng = np.random.default_rng([seed, 8])  # the learner's own draws
        self.updates = 0
        # where it may act (learning.masks); the jaws' room is checked once it is frozen
        self.masks = ActionMasks(config.masks, config.net.rotations)

    def frozen(self) -> ASRAgent:
        """This policy as stage 2 and evaluation use it: the same network (its weights are
        shared, not copied), acting with the jaws' room checked where its config asks."""
        view = copy.copy(self)
        view.masks = self.masks.checking_jaws()
        return view

    # -- acting --------------------------------------------------------------------------------
    @property
    def levels(self) -> int:
        return self.masks.levels

    def levels_at(self, flag: int) -> int:
        return self.masks.levels_at(flag)

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        """A numpy array (a batch's, a heightmap) on the agent's device."""
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device, non_blocking=True)

    def _one(self, heightmap: np.ndarray, flag: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A batch of one (heightmap, flag) on the agent's device."""
        hm = self._tensor(np.asarray(heightmap, dtype=np.float32)).unsqueeze(0)
        return hm, torch.tensor([float(flag)], device=self.device)

    @torch.no_grad()
    def q1_levels(self, heightmap: np.ndarray, flag: int) -> np.ndarray:
        """[L, H, W]: the Q1 map of each level open at `flag`."""
        q = self.net.q1_levels(*self._one(heightmap, flag))[0].cpu().numpy()
        return q[: self.levels_at(flag)]

    def q1_map(self, heightmap: np.ndarray, flag: int) -> np.ndarray:
        return self.q1_levels(heightmap, flag)[0]

    def value(self, heightmap: np.ndarray, flag: int) -> float:
        """V(s) = max over allowed pixels (and levels) of the Q1 map; 0 for a grasping policy
        facing a scene with nothing to grasp (its confidence that a pick succeeds)."""
        if self.masks.nothing_to_grasp(heightmap, flag):
            return 0.0
        return float(self.q1_levels(heightmap, flag)[self.masks.level_masks(heightmap, flag)].max())

    @torch.no_grad()
    def act(
        self, heightmap: np.ndarray, flag: int, epsilon: float, avoid: np.ndarray | None = None
    ) -> Decision:
        """`avoid`: pixels ruled out besides the mask (learning.selector.RepeatGuard),
        ignored where it would leave nothing to choose."""
        q1 = self.q1_levels(heightmap, flag)
        mask = self.masks.level_masks(heightmap, flag)
        if avoid is not None and (mask & ~avoid).any():
            mask = mask & ~avoid
        masked = np.where(mask, q1, -np.inf)
        value = float(masked.max())
        explored = bool(self.rng.random() < epsilon)
        if explored:
            # a level first, uniformly among those with an allowed pixel, then a pixel of it:
            # uniform over (level, pixel) pairs starved the skim, whose mask is the smaller
            open_levels = [k for k in range(len(mask)) if mask[k].any()]
            level = (
                open_levels[int(self.rng.integers(len(open_levels)))]
                if len(open_levels) > 1
                else open_levels[0]
            )
            rows, cols = np.nonzero(mask[level])
            k = int(self.rng.integers(len(rows)))
            pixel = (int(rows[k]), int(cols[k]))
        else:
            level, row, col = (int(v) for v in np.unravel_index(int(np.argmax(masked)), q1.shape))
            pixel = (row, col)
        if self.net.planar:
            return Decision(
                pixel, 0, q1[level], np.zeros(1, np.float32), value, explored, level=level
            )
        q1 = q1[0]
        at = torch.tensor([pixel], device=self.device)
        q2 = self.net.q2_values(*self._one(heightmap, flag), at)[0].cpu().numpy()
        fits = self.masks.rotations_at(heightmap, flag, pixel)
        if explored:
            options = np.nonzero(fits)[0]
            rotation = int(options[int(self.rng.integers(len(options)))])
        else:
            rotation = int(np.argmax(np.where(fits, q2, -np.inf)))
        decision = Decision(pixel, rotation, q1, q2, value, explored)  # type: ignore[arg-type]
        if self.net.six_dof is not None:
            decision = self._six_dof(heightmap, decision, epsilon)
        return decision

    def _six_dof(self, heightmap: np.ndarray, d: Decision, epsilon: float) -> Decision:
        """Q3 (z) on the crop aligned by (x, y, psi), then Q4 and Q5 (the tilts) on its
        occupancy at that height; exploring when the pixel was explored, and on their own
        draw at a greedy pixel: a random pixel seldom lands on an object, so the heads'
        other bins went untried where a grasp could hold (Drag-Pick 43 kept one tilt)."""
        explore = d.explored or bool(self.rng.random() < epsilon)
        hm = self._one(heightmap, 0)[0]
        at = torch.tensor([d.pixel], device=self.device)
        psi = torch.tensor([d.rotation_bin], device=self.device)
        q3 = self.net.z_values(hm, at, psi)[0].cpu().numpy()
        allowed = self.masks.z_mask(heightmap, d.pixel, self.config.net.six_dof.z_centres())
        if explore:
            options = np.nonzero(allowed)[0]
            z = int(options[int(self.rng.integers(len(options)))])
        else:
            z = int(np.argmax(np.where(allowed, q3, -np.inf)))
        q4, q5 = (
            q[0].cpu().numpy()
            for q in self.net.tilt_values(hm, at, psi, torch.tensor([z], device=self.device))
        )
        if explore:
            phi, theta = (int(b) for b in self.rng.integers(len(q4), size=2))
        else:
            phi, theta = int(np.argmax(q4)), int(np.argmax(q5))
        return replace(d, z_bin=z, phi_bin=phi, theta_bin=theta, q3=q3, q4=q4, q5=q5)

    # -- learning ------------------------------------------------------------------------------
    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on Huber(Q1(s, x, y), y) + Huber(Q2(s, psi | x, y), y)."""
        cfg = self.config
        if cfg.augment:
            six = cfg.net.six_dof
            tilts = 0 if six is None else six.tilt_bins
            batch = transformed(batch, cfg.net.rotations, self.augment_rng, tilts)
        hm, flags = self._tensor(batch.heightmaps), self._tensor(batch.flags)
        pixels, rewards = self._tensor(batch.pixels), self._tensor(batch.rewards)
        target = rewards
        known = np.zeros(len(batch.rewards), bool)
        if cfg.return_target and batch.returns is not None:
            known = ~np.isnan(batch.returns)
        if self.target is not None and not known.all():
            not_done = 1 - self._tensor(batch.dones)
            target = rewards + cfg.gamma * not_done * self._next_value(batch)
        if known.any():
            returns = self._tensor(np.nan_to_num(batch.returns))
            target = torch.where(self._tensor(known), returns, target)
        b = torch.arange(len(rewards), device=self.device)
        bins = self._tensor(batch.action_bins)
        levels = bins if self.levels > 1 else torch.zeros_like(b)
        q1 = self.net.q1_levels(hm, flags)[b, levels, pixels[:, 0], pixels[:, 1]]
        loss1 = F.huber_loss(q1, target, delta=cfg.huber_delta)
        loss2 = torch.zeros((), device=self.device)
        if not self.net.planar:
            q2 = self.net.q2_values(hm, flags, pixels)[b, bins]
            loss2 = F.huber_loss(q2, target, delta=cfg.huber_delta)
        losses = {"loss_q1": loss1, "loss_q2": loss2}
        if self.net.six_dof is not None and batch.pose_bins is not None:
            # Q3-Q5 at the executed (z, phi, theta), against the same target as Q1 and Q2
            z, phi, theta = self._tensor(batch.pose_bins).unbind(1)
            q3 = self.net.z_values(hm, pixels, bins)[b, z]
            q4, q5 = self.net.tilt_values(hm, pixels, bins, z)
            losses["loss_q3"] = F.huber_loss(q3, target, delta=cfg.huber_delta)
            losses["loss_q4"] = F.huber_loss(q4[b, phi], target, delta=cfg.huber_delta)
            losses["loss_q5"] = F.huber_loss(q5[b, theta], target, delta=cfg.huber_delta)
        self.optimizer.zero_grad(set_to_none=True)
        sum(losses.values()).backward()
        self.optimizer.step()
        self.updates += 1
        if self.target is not None and self.updates % cfg.target_update_steps == 0:
            self.target.load_state_dict(self.net.state_dict())
        return {name: loss.item() for name, loss in losses.items()}

    @torch.no_grad()
    def _next_value(self, batch: Batch) -> torch.Tensor:
        """max_a' Q_target(s', a'): the greedy pixel of Q1, then the best rotation there."""
        assert self.target is not None
        hm, flags = self._tensor(batch.next_heightmaps), self._tensor(batch.next_flags)
        if self.target.planar:  # the best allowed (level, pixel)
            q = self.target.q1_levels(hm, flags)
            masks = np.zeros(q.shape, bool)
            for i, (h, f) in enumerate(zip(batch.next_heightmaps, batch.next_flags)):
                m = self.masks.level_masks(h, f)
                masks[i, : len(m)] = m
            return torch.where(self._tensor(masks), q, -torch.inf).flatten(1).amax(1)
        q1 = self.target.q1_map(hm, flags)
        masks = self._tensor(
            np.stack(
                [
                    self.masks.action_mask(h, f)
                    for h, f in zip(batch.next_heightmaps, batch.next_flags)
                ]
            )
        )
        flat = torch.where(masks, q1, torch.full_like(q1, -torch.inf)).flatten(1).argmax(1)
        pixels = torch.stack([flat // q1.shape[-1], flat % q1.shape[-1]], 1)
        return self.target.q2_values(hm, flags, pixels).amax(1)

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """On the CPU, whatever the agent's device: a checkpoint loads anywhere."""
        return {
            "net": to_cpu(self.net.state_dict()),
            "optimizer": to_cpu(self.optimizer.state_dict()),
            "target": None if self.target is None else to_cpu(self.target.state_dict()),
            "updates": self.updates,
            "rng": self.rng.bit_generator.state,
            "augment_rng": self.augment_rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """From any device's checkpoint: the weights are copied onto this agent's device and
        torch's Adam moves its moments to its parameters' device."""
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.target is not None and state.get("target") is not None:
            self.target.load_state_dict(state["target"])
        self.updates = int(state["updates"])
        self.rng.bit_generator.state = state["rng"]
        if "augment_rng" in state:  # checkpoints before the augmentation had none
            self.augment_rng.bit_generator.state = state["augment_rng"]
