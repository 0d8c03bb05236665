"""The action masks of one policy: its config (`MaskConfig`, chosen by the task) and the
rules applied to a heightmap (`ActionMasks`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from learning.masks.jaw_clearance import JawGeometry, clear_grasps
from learning.masks.push_lines import object_centres, through_objects

MASK_MODES = ("objects", "near-objects", "all")


@dataclass(frozen=True)
class MaskConfig:
    # Which pixels a policy may choose, per state flag (index = flag; missing = "all"):
    # "objects": above `min_height_m` (grasps, after Wang et al.); "near-objects": within
    # `near_objects_px` of an object, with the closed fingers clear of every object and of the
    # bin walls (where a push can start: the fingers go down to the table beside it); "all".
    flag_masks: tuple[str, ...] = ("objects",)
    min_height_m: float = 0.01
    near_objects_px: int = 20  # 6.25 cm
    # Half the closed 2F-140 pads' footprint (2.2 x 2.4 cm), 1.25 cm: a pre-push closer to an
    # object or to the bin wall (just outside the heightmap) lands on it, and a push from on
    # top slides over the block. Without this margin Block-Push's supporting policy learnt to
    # pre-push onto the block's edge, or onto the wall behind it, and pushed nothing.
    finger_clearance_px: int = 4
    # A Push may only end on a line from the fingers through an object (push_lines;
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
    # grasp's top, clear of neighbours and of the bin walls (jaw_clearance; 0: off). While it
    # learns it tries every grasp: its V^M must learn that clutter is hard (see
    # app.domains.tasks). The jaws in pixels: app.domains.tasks sets them from the gripper's
    # opening and pads.
    jaw_clearance_m: float = 0.0
    jaw_opening_px: float = 27.2  # 8.5 cm
    jaw_pad_length_px: float = 7.04  # 2.2 cm
    jaw_pad_thickness_px: float = 3.84  # 1.2 cm
    jaw_top_window_px: int = 3  # the grasp's top: the highest point this near (the app's)

    @property
    def levels(self) -> int:
        return max(len(self.level_heights_m), 1)

    def mode(self, flag: int) -> str:
        """The action mask of a state flag (`flag_masks`; missing: "all")."""
        flag = int(flag)
        return self.flag_masks[flag] if 0 <= flag < len(self.flag_masks) else "all"

    def object_height_m(self, level: int = 0) -> float:
        """What counts as an object at a level: taller than the fingers there."""
        if not self.level_heights_m:
            return self.min_height_m
        return max(self.min_height_m, self.level_heights_m[level] - self.level_margin_m)


def push_ends(
    config: MaskConfig, scene: np.ndarray, start: tuple[int, int], fingers_z_m: float = 0.0
) -> np.ndarray:
    """Where a Push from `start` (the fingers' pixel, `fingers_z_m` above the table) may end
    under a policy's masks (push_lines), through what stands taller than the fingers: a
    skim's line must meet what lies on the block, not the block."""
    floor = config.min_height_m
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


class ActionMasks:
    """One policy's masks on a heightmap. `rotations`: its psi bins (the jaws' check tries
    each; 1: a planar policy, which never checks the jaws). The jaws' room is checked only
    once the policy is frozen (`checking_jaws`)."""

    def __init__(self, config: MaskConfig, rotations: int, checks_jaws: bool = False) -> None:
        self.config = config
        self.rotations = rotations
        self.checks_jaws = checks_jaws
        self._clear_cache: tuple[np.ndarray, np.ndarray] | None = None

    def checking_jaws(self) -> ActionMasks:
        return ActionMasks(self.config, self.rotations, checks_jaws=True)

    @property
    def levels(self) -> int:
        return self.config.levels

    def levels_at(self, flag: int) -> int:
        """Levels open at a flag: all of them for the first primitive, else level 0."""
        return self.levels if int(flag) == 0 else 1

    def nothing_to_grasp(self, heightmap: np.ndarray, flag: int) -> bool:
        """A grasping mask facing a scene with nothing above the table."""
        return (
            self.config.mode(flag) == "objects" and not (heightmap > self.config.min_height_m).any()
        )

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
        if not self.checks_jaws or cfg.jaw_clearance_m <= 0 or self.rotations == 1:
            return None
        hm = np.asarray(heightmap, dtype=np.float32)
        if self._clear_cache is not None and np.array_equal(self._clear_cache[0], hm):
            return self._clear_cache[1]
        jaws = JawGeometry(
            cfg.jaw_opening_px,
            cfg.jaw_pad_length_px,
            cfg.jaw_pad_thickness_px,
            cfg.jaw_top_window_px,
        )
        yaws = tuple(k * np.pi / self.rotations for k in range(self.rotations))
        clear = clear_grasps(hm, yaws, jaws, cfg.jaw_clearance_m)
        self._clear_cache = (hm.copy(), clear)
        return clear

    def action_mask(self, heightmap: np.ndarray, flag: int, level: int = 0) -> np.ndarray:
        cfg = self.config
        mode = cfg.mode(flag)
        if mode not in MASK_MODES:
            raise ValueError(
                f"unknown action mask {mode!r}; choose one of: {', '.join(MASK_MODES)}"
            )
        if mode == "all":
            return np.ones(heightmap.shape, dtype=bool)
        objects = heightmap > cfg.object_height_m(level)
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

    def rotations_at(self, heightmap: np.ndarray, flag: int, pixel: tuple[int, int]) -> np.ndarray:
        """[R] bool: the rotations open at a pixel (all, unless the jaws' room is checked
        there and some rotation has it)."""
        clear = self.clear_grasps(heightmap) if self.config.mode(flag) == "objects" else None
        if clear is None or not clear[:, pixel[0], pixel[1]].any():
            return np.ones(self.rotations, dtype=bool)
        return clear[:, pixel[0], pixel[1]]

    def z_mask(
        self, heightmap: np.ndarray, pixel: tuple[int, int], z_centres: np.ndarray
    ) -> np.ndarray:
        """[z_bins] bool: heights at or below the grasp's top (the highest point within
        `jaw_top_window_px`), where closing jaws can meet it; the lowest bin if none is."""
        r, (row, col) = self.config.jaw_top_window_px, pixel
        top = float(heightmap[max(row - r, 0) : row + r + 1, max(col - r, 0) : col + r + 1].max())
        mask = z_centres <= top
        mask[0] = mask[0] or not mask.any()
        return mask
