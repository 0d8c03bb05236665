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
from learning.jaw_clearance import JawGeometry, clear_grasps
from learning.networks import NetConfig, QNetwork
from learning.push_lines import object_centres, through_objects
from learning.replay import Batch

MASK_MODES = ("objects", "near-objects", "all")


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
    # Which pixels a policy may choose, per state flag (index = flag; missing = "all"):
    # "objects": above `mask_min_height_m` (grasps, after Wang et al.); "near-objects": within
    # `near_objects_px` of an object, with the closed fingers clear of every object and of the
    # bin walls (where a push can start: the fingers go down to the table beside it); "all".
    flag_masks: tuple[str, ...] = ("objects",)
    mask_min_height_m: float = 0.01
    near_objects_px: int = 20  # 6.25 cm
    # Half the closed 2F-140 pads' footprint (2.2 x 2.4 cm), 1.25 cm: a pre-push closer to an
    # object or to the bin wall (just outside the heightmap) lands on it, and a push from on
    # top slides over the block. Without this margin Block-Push's supporting policy learnt to
    # pre-push onto the block's edge, or onto the wall behind it, and pushed nothing.
    finger_clearance_px: int = 4
    # A Push may only end on a line from the fingers through an object (learning.push_lines;
    # app.training.acting applies it, where the fingers' pixel is known), greedy or exploring.
    push_through_objects: bool = False
    push_inside_px: int = 0  # ... through the objects' cores: eroded by this many pixels
    push_max_px: int = 0  # ... at most this far past the object's near face (0: anywhere)
    push_min_px: int = 4  # ... at least this far past it
    push_through_centres: bool = False  # ... within 1 cm of an object's centre, not its core
    # A planar policy whose first primitive also chooses its height: the fingertips' height
    # above the table at each level (net.levels of them; empty: one level, the masks above).
    # At a level the "near-objects" mask counts as objects what stands taller than the
    # fingers (less `level_margin_m`): what a push at that height meets, and what blocks them.
    level_heights_m: tuple[float, ...] = ()
    level_margin_m: float = 0.005
    # Once frozen (ASRAgent.frozen), a grasping policy's "objects" mask offers a (pixel,
    # rotation) only where both open jaw pads come down at least `jaw_clearance_m` below the
    # grasp's top, clear of neighbours and of the bin walls (learning.jaw_clearance; 0: off).
    # While it learns it tries every grasp: its V^M must learn that clutter is hard (see
    # app.domains.tasks). The jaws in pixels: app.domains.tasks sets them from the gripper's
    # opening and pads.
    jaw_clearance_m: float = 0.0
    jaw_opening_px: float = 27.2  # 8.5 cm
    jaw_pad_length_px: float = 7.04  # 2.2 cm
    jaw_pad_thickness_px: float = 3.84  # 1.2 cm
    jaw_top_window_px: int = 3  # the grasp's top: the highest point this near (the app's)
    # Each sampled transition in one of its 8 turns and mirrors (learning.augment): the
    # non-equivariant baselines' substitute for the symmetry built into the C4 networks.
    augment: bool = False
    net: NetConfig = field(default_factory=NetConfig)

    def __post_init__(self) -> None:
        if self.net.levels != max(len(self.level_heights_m), 1):
            raise ValueError(
                f"net.levels is {self.net.levels} but there are "
                f"{len(self.level_heights_m)} level heights"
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


def push_ends(
    config: AgentConfig, scene: np.ndarray, start: tuple[int, int], fingers_z_m: float = 0.0
) -> np.ndarray:
    """Where a Push from `start` (the fingers' pixel, `fingers_z_m` above the table) may end
    under a policy's settings (learning.push_lines), through what stands taller than the
    fingers: a skim's line must meet what lies on the block, not the block."""
    floor = config.mask_min_height_m
    if config.level_heights_m:
        floor = max(floor, fingers_z_m - config.level_margin_m)
    objects = scene > floor
    cores = object_centres(objects) if config.push_through_centres else None
    return through_objects(
        objects,
        start,
        beyond_px=config.push_min_px,
        inside_px=config.push_inside_px,
        max_px=config.push_max_px,
        cores=cores,
    )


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
        self.checks_jaws = False  # see frozen()
        self._clear_cache: tuple[np.ndarray, np.ndarray] | None = None

    def frozen(self) -> ASRAgent:
        """This policy as stage 2 and evaluation use it: the same network (its weights are
        shared, not copied), acting with the jaws' room checked where its config asks."""
        view = copy.copy(self)
        view.checks_jaws = True
        view._clear_cache = None
        return view

    # -- acting --------------------------------------------------------------------------------
    @property
    def levels(self) -> int:
        return max(len(self.config.level_heights_m), 1)

    def object_height_m(self, level: int = 0) -> float:
        """What counts as an object at a level: taller than the fingers there."""
        cfg = self.config
        if not cfg.level_heights_m:
            return cfg.mask_min_height_m
        return max(cfg.mask_min_height_m, cfg.level_heights_m[level] - cfg.level_margin_m)

    def levels_at(self, flag: int) -> int:
        """Levels open at a flag: all of them for the first primitive, else level 0."""
        return self.levels if int(flag) == 0 else 1

    def level_masks(self, heightmap: np.ndarray, flag: int) -> np.ndarray:
        """[L, H, W]: the action mask of each level open at `flag`."""
        return np.stack(
            [self.action_mask(heightmap, flag, level) for level in range(self.levels_at(flag))]
        )

    def clear_grasps(self, heightmap: np.ndarray) -> np.ndarray | None:
        """[R, H, W]: the rotations at each pixel where the open jaws fit (None: not checked:
        a policy that is learning, or one whose config does not ask for it).
        The last heightmap's answer is kept: act and value ask it of the same scene."""
        cfg = self.config
        if not self.checks_jaws or cfg.jaw_clearance_m <= 0 or self.net.planar:
            return None
        hm = np.asarray(heightmap, dtype=np.float32)
        if self._clear_cache is not None and np.array_equal(self._clear_cache[0], hm):
            return self._clear_cache[1]
        rotations = cfg.net.rotations
        jaws = JawGeometry(
            cfg.jaw_opening_px,
            cfg.jaw_pad_length_px,
            cfg.jaw_pad_thickness_px,
            cfg.jaw_top_window_px,
        )
        clear = clear_grasps(
            hm, tuple(k * np.pi / rotations for k in range(rotations)), jaws, cfg.jaw_clearance_m
        )
        self._clear_cache = (hm.copy(), clear)
        return clear

    def mask_mode(self, flag: int) -> str:
        """The action mask of a state flag (AgentConfig.flag_masks; missing: "all")."""
        masks, flag = self.config.flag_masks, int(flag)
        return masks[flag] if 0 <= flag < len(masks) else "all"

    def action_mask(self, heightmap: np.ndarray, flag: int, level: int = 0) -> np.ndarray:
        cfg = self.config
        mode = self.mask_mode(flag)
        if mode not in MASK_MODES:
            raise ValueError(
                f"unknown action mask {mode!r}; choose one of: {', '.join(MASK_MODES)}"
            )
        if mode == "all":
            return np.ones(heightmap.shape, dtype=bool)
        objects = heightmap > self.object_height_m(level)
        if level > 0 and not objects.any():  # nothing this high to push
            return np.zeros(heightmap.shape, dtype=bool)
        if not objects.any():
            return np.ones(heightmap.shape, dtype=bool)
        if mode == "objects":
            clear = self.clear_grasps(heightmap)
            if clear is None:
                return objects
            fits = objects & clear.any(0)
            # packed clutter may leave no grasp with room for the jaws: then any object
            return fits if fits.any() else objects
        occupied = torch.from_numpy(objects).float()[None, None]
        k, c = 2 * cfg.near_objects_px + 1, 2 * cfg.finger_clearance_px + 1
        near = F.max_pool2d(occupied, k, 1, k // 2)[0, 0].numpy().astype(bool)
        # the bin walls stand just outside the heightmap: its border blocks the fingers too
        walled = F.pad(occupied, (c // 2,) * 4, value=1.0)
        blocked = F.max_pool2d(walled, c, 1)[0, 0].numpy().astype(bool)
        allowed = near & ~blocked
        # packed clutter may leave no clear spot: then beside an object is the best there is
        return allowed if allowed.any() else near & ~objects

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
        if (
            self.mask_mode(flag) == "objects"
            and not (heightmap > self.config.mask_min_height_m).any()
        ):
            return 0.0
        return float(self.q1_levels(heightmap, flag)[self.level_masks(heightmap, flag)].max())

    @torch.no_grad()
    def act(
        self, heightmap: np.ndarray, flag: int, epsilon: float, avoid: np.ndarray | None = None
    ) -> Decision:
        """`avoid`: pixels ruled out besides the mask (learning.selector.RepeatGuard),
        ignored where it would leave nothing to choose."""
        q1 = self.q1_levels(heightmap, flag)
        mask = self.level_masks(heightmap, flag)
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
        fits = self._rotations_at(heightmap, flag, pixel, len(q2))
        if explored:
            options = np.nonzero(fits)[0]
            rotation = int(options[int(self.rng.integers(len(options)))])
        else:
            rotation = int(np.argmax(np.where(fits, q2, -np.inf)))
        decision = Decision(pixel, rotation, q1, q2, value, explored)  # type: ignore[arg-type]
        if self.net.six_dof is not None:
            decision = self._six_dof(heightmap, decision)
        return decision

    def z_mask(self, heightmap: np.ndarray, pixel: tuple[int, int]) -> np.ndarray:
        """[z_bins] bool: heights at or below the grasp's top (the highest point within
        `jaw_top_window_px`), where closing jaws can meet it; the lowest bin if none is."""
        six = self.config.net.six_dof
        assert six is not None
        r, (row, col) = self.config.jaw_top_window_px, pixel
        top = float(heightmap[max(row - r, 0) : row + r + 1, max(col - r, 0) : col + r + 1].max())
        mask = six.z_centres() <= top
        mask[0] = mask[0] or not mask.any()
        return mask

    def _six_dof(self, heightmap: np.ndarray, d: Decision) -> Decision:
        """Q3 (z) on the crop aligned by (x, y, psi), then Q4 and Q5 (the tilts) on its
        occupancy at that height; exploring when the pixel was explored."""
        hm = self._one(heightmap, 0)[0]
        at = torch.tensor([d.pixel], device=self.device)
        psi = torch.tensor([d.rotation_bin], device=self.device)
        q3 = self.net.z_values(hm, at, psi)[0].cpu().numpy()
        allowed = self.z_mask(heightmap, d.pixel)
        if d.explored:
            options = np.nonzero(allowed)[0]
            z = int(options[int(self.rng.integers(len(options)))])
        else:
            z = int(np.argmax(np.where(allowed, q3, -np.inf)))
        q4, q5 = (
            q[0].cpu().numpy()
            for q in self.net.tilt_values(hm, at, psi, torch.tensor([z], device=self.device))
        )
        if d.explored:
            phi, theta = (int(b) for b in self.rng.integers(len(q4), size=2))
        else:
            phi, theta = int(np.argmax(q4)), int(np.argmax(q5))
        return replace(d, z_bin=z, phi_bin=phi, theta_bin=theta, q3=q3, q4=q4, q5=q5)

    def _rotations_at(
        self, heightmap: np.ndarray, flag: int, pixel: tuple[int, int], rotations: int
    ) -> np.ndarray:
        """[R] bool: the rotations open at a pixel (all, unless the jaws' room is checked
        there and some rotation has it)."""
        clear = self.clear_grasps(heightmap) if self.mask_mode(flag) == "objects" else None
        if clear is None or not clear[:, pixel[0], pixel[1]].any():
            return np.ones(rotations, dtype=bool)
        return clear[:, pixel[0], pixel[1]]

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
                m = self.level_masks(h, f)
                masks[i, : len(m)] = m
            return torch.where(self._tensor(masks), q, -torch.inf).flatten(1).amax(1)
        q1 = self.target.q1_map(hm, flags)
        masks = self._tensor(
            np.stack(
                [self.action_mask(h, f) for h, f in zip(batch.next_heightmaps, batch.next_flags)]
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
