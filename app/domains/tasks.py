"""Tasks as data: Tables II-IV of the paper (sigma, beta, primitives, discretisation)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from learning.agent import AgentConfig
from learning.masks.action_masks import MaskConfig
from learning.six_dof import SixDofConfig
from robot.fingers import PREGRASP_WIDTH_M, FingerGeometry
from robot.placement import PlacementRegion
from robot.types import Primitive, Tool
from robot.workspace import GRASP_TOP_RADIUS_PX, Workspace

PRE_PRIMITIVE_Z_M = (
    0.01  # Pre-Push / Pre-Drag fingertips 1 cm above the table: the descent stops on contact
)


class TaskError(ValueError):
    """An unknown task name or an inconsistent task definition."""


TOOL_LABELS = {Tool.JAWS: "JP", Tool.SUCTION: "S"}  # Table III's names


@dataclass(frozen=True)
class PolicySpec:
    """One policy's primitives (in sequence) and its action discretisation (Table IV)."""

    primitives: tuple[Primitive, ...]
    tool: Tool = Tool.JAWS  # Table III: the gripper its primitives use
    pixels: int = 128
    rotations: int = 16  # bins over [0, pi); non-grasping primitives use only (x, y)
    # A pushing policy's reach, in pixels (3.125 mm at 128 over 0.4 m); None: MaskConfig's.
    # How close to an object a Pre-Push lands, and how far a Push may go once it meets one.
    pre_push_near_px: int | None = None
    push_max_px: int | None = None
    push_min_px: int | None = None  # ... and at least this far (None: MaskConfig's)
    push_through_centres: bool = False  # a Push's line passes within 1 cm of an object's centre
    # ... through objects eroded by this many pixels (None: PUSH_INSIDE_PX); 0 for thin
    # parts, such as a drawer's handle, which erosion would remove
    push_inside_px: int | None = None
    # A second Pre-Push level: the fingertips this high above the table (a skim over a
    # block's top, under what lies on it); the policy chooses the level with the pixel.
    skim_height_m: float | None = None
    # Once frozen (stage 2, evaluation), a Pick only where both open jaw pads come down this
    # far below the grasp's top, clear of neighbours and walls (learning.masks.jaw_clearance);
    # None: wherever the policy likes. Stage 1 always tries every grasp.
    jaw_clearance_m: float | None = None
    # Table IV's 6-DOF grasps (Drag-Pick's main): z and two tilts from Q3-Q5 besides
    # (x, y, psi); None: top-down, the grasp's height read off the heightmap.
    six_dof: SixDofConfig | None = None
    # Q1 also sees each pixel's distance from the workspace's centre (NetConfig.radial_plane)
    position_input: bool = False

    @property
    def planar_only(self) -> bool:
        return not any(p.is_grasping for p in self.primitives)

    def describe(self) -> str:
        acts = " -> ".join(p.value for p in self.primitives) + f" [{TOOL_LABELS[self.tool]}]"
        space = f"xy {self.pixels}^2" + ("" if self.planar_only else f" x psi {self.rotations}")
        if (six := self.six_dof) is not None:
            lo, hi = six.z_range_m
            space += (
                f" x z {six.z_bins} ({lo:.2f}-{hi:.2f} m) x phi, theta {six.tilt_bins} "
                f"(+-{math.degrees(six.tilt_max_rad):.0f} deg)"
            )
        if self.pre_push_near_px is not None:
            space += f"; pre-push within {self.pre_push_near_px} px of an object"
        if self.push_max_px is not None:
            low = "" if self.push_min_px is None else f"{self.push_min_px}-"
            space += f"; push {low or '<= '}{self.push_max_px} px past it"
        if self.push_through_centres:
            space += "; push through its centre"
        if self.skim_height_m is not None:
            space += (
                f"; pre-push at {PRE_PRIMITIVE_Z_M * 100:.0f} or "
                f"{self.skim_height_m * 100:.1f} cm (skim)"
            )
        if self.jaw_clearance_m is not None:
            space += (
                f"; once frozen, only where the jaws get {self.jaw_clearance_m * 100:.0f} cm "
                "down clear of neighbours"
            )
        return f"{acts} ({space})"


@dataclass(frozen=True)
class TaskSpec:
    name: str
    summary: str
    sigma: float  # Table III: the main policy acts while V^M(s) >= sigma
    beta: float | None  # Table II: bonus reward; None = value-based reward only
    main: PolicySpec
    support: PolicySpec
    scene: str  # scene generator of the sim backend
    reset: str  # autonomous reset routine (app.domains.resets)
    region: PlacementRegion = PlacementRegion()  # where scenes and resets put objects
    success: str = "gripper"  # or "target-colour": side-camera colour filter on the held object
    bonus: str | None = None  # "support-pick": the supporting Pick held an object;
    #                           "main-pick": the main pick right after the supporting episode
    #                           "support-contact": the supporting Pre-Drag's cup sealed
    main_reach_limited: bool = True  # the scenario limits the main arm to the easy region
    scene_every: int | None = None  # resets ask for a fresh scene every N episodes
    eval_objects: str = "train"  # evaluate on the training or the held-out object set
    # Stage 1's picks: Targeted-Pick's V^M needs more of them before it tells a free target
    # from a buried one (docs/experiments.md, "Targeted-Pick").
    main_steps: int = 1500
    # Stage 2's cap on supporting primitives (its evidence ends it earlier): room for the
    # 40 supported episodes its rule judges on; a Targeted-Pick episode takes about 17
    # (up to 12 supporting episodes), so 600 judged only 34 of them (docs/experiments.md)
    support_steps: int = 600
    # Supporting episodes (pre -> act) in one task episode before the main policy acts
    # regardless; the paper caps none, the cap keeps a policy that cannot raise V^M from
    # pushing forever.
    max_support_episodes: int = 3
    # Bin clearing (Drag-Pick): an episode is the whole bin, within `bin_primitive_cap`
    # primitives, picks going on until it is empty; scored by objects picked over those the
    # scene held (Cell.objects_in_scene; `objects_per_scene` where the cell cannot count,
    # as the operator's prompt asks for them). Other tasks: one pick per episode.
    clear_bin: bool = False
    objects_per_scene: int = 1
    bin_primitive_cap: int = 0

    @property
    def tools(self) -> frozenset[Tool]:
        """The grippers the cell needs for this task."""
        return frozenset({self.main.tool, self.support.tool})


PICK_MAIN = PolicySpec((Primitive.PICK,))
# Block-Pick's main policy sees where each pixel lies (its arm reaches the centre only), so
# V^M tells a reachable block from an unreachable one from ~300 picks on instead of 450-750.
# Block-Push's keeps PICK_MAIN: with the position a V^M that is 0 until the block is in reach
# paid 8 of 300 exploring pushes, against the smoother one's partial credit
# (docs/experiments.md, "Training that ends on evidence").
BLOCK_MAIN = PolicySpec((Primitive.PICK,), position_input=True)
# Block-Push brings one block into reach: its Pre-Push lands within 3 cm of the block, its
# Push travels at most 15 cm past it and passes within 1 cm of its centre, so no push crosses
# the whole bin (on the real cell that throws objects out). Targeted-Pick's pushes separate a
# pile and keep the defaults, plus a skim 8 mm above the target's top that pushes what lies
# on it off (docs/experiments.md, "Block-Push", "Targeted-Pick").
TARGET_SKIM_HEIGHT_M = 0.043
# The frozen main policy (stage 2, evaluation) picks only where both open jaw pads come 1 cm
# below the grasp's top (learning.masks.jaw_clearance): confident picks came up empty on a pad that
# landed on a neighbour. Stage 1 tries every grasp, so that V^M learns what clutter costs.
TARGET_JAW_CLEARANCE_M = 0.01
# A buried target takes several pushes (docs/experiments.md: caps 3 / 6 / 12 / 20 compared).
TARGET_MAX_SUPPORT_EPISODES = 12
BLOCK_PRE_PUSH_NEAR_PX = 10
BLOCK_PUSH_MAX_PX = 48
# Drawer-Pick pulls the drawer open by its handle: the closed jaws come down in the gap
# behind the bar and push it away. The bar is 1 cm thick, so the push lines run through
# objects as they are (no erosion); a pull ends 6-15 cm past what it meets, which opens a
# drawer 7 cm or more (its object in view). Pre-pushes within 2 cm of an object and the
# longer pulls took random supporting episodes from 9 to 17 % and more successful
# (docs/experiments.md, "Drawer-Pick").
DRAWER_PRE_PUSH_NEAR_PX = 6
DRAWER_PUSH_MIN_PX = 20
DRAWER_PUSH_MAX_PX = 48
# Drag-Pick: 9 objects, each corner block a Pre-Drag, a Drag and a pick at least (17
# primitives for a clean sweep); a bin gets 30. Training refills the bin once it is empty
# or after 15 episodes, so the main policy also learns what a corner block costs.
DRAG_BIN_PRIMITIVE_CAP = 30
DRAG_SCENE_EVERY = 15

TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec(
            name="block-pick",
            summary="pick one block; half the time it lies outside the main arm's reach and "
            "the supporting policy picks and re-places it",
            sigma=0.5,
            beta=0.05,
            bonus="support-pick",
            main=BLOCK_MAIN,
            support=PolicySpec((Primitive.PICK, Primitive.PLACE)),
            scene="single-block",
            reset="block-centroid",
        ),
        TaskSpec(
            name="block-push",
            summary="pick one block; out of reach, the supporting policy pushes it back",
            sigma=0.5,
            beta=0.05,
            bonus="main-pick",
            main=PICK_MAIN,
            support=PolicySpec(
                (Primitive.PRE_PUSH, Primitive.PUSH),
                rotations=1,
                pre_push_near_px=BLOCK_PRE_PUSH_NEAR_PX,
                push_max_px=BLOCK_PUSH_MAX_PX,
                push_through_centres=True,
            ),
            scene="single-block",
            reset="block-centroid",
        ),
        TaskSpec(
            name="targeted-pick",
            summary="pick the red target block among distractors; half the time it is "
            "buried among them and the supporting policy pushes it free",
            sigma=0.7,
            beta=None,
            main=replace(PICK_MAIN, jaw_clearance_m=TARGET_JAW_CLEARANCE_M),
            support=PolicySpec(
                (Primitive.PRE_PUSH, Primitive.PUSH),
                rotations=1,
                skim_height_m=TARGET_SKIM_HEIGHT_M,
            ),
            scene="target-clutter",
            reset="place-held",
            success="target-colour",
            main_reach_limited=False,
            scene_every=6,
            eval_objects="test",
            main_steps=5000,
            support_steps=1500,
            max_support_episodes=TARGET_MAX_SUPPORT_EPISODES,
        ),
        TaskSpec(
            name="drag-pick",
            summary="clear the bin: free objects, and four red blocks in the corners that "
            "the jaws cannot grasp until the supporting policy drags them out with the "
            "suction cup",
            sigma=0.6,
            beta=0.05,
            bonus="support-contact",
            main=replace(PICK_MAIN, six_dof=SixDofConfig(pixel_m=Workspace().resolution_m)),
            support=PolicySpec(
                (Primitive.PRE_DRAG, Primitive.DRAG), tool=Tool.SUCTION, rotations=1
            ),
            scene="drag-bin",
            reset="clear-bin",
            main_reach_limited=False,
            scene_every=DRAG_SCENE_EVERY,
            clear_bin=True,
            objects_per_scene=9,
            bin_primitive_cap=DRAG_BIN_PRIMITIVE_CAP,
        ),
        TaskSpec(
            name="drawer-pick",
            summary="pick the object in the drawer with the suction cup; half the time the "
            "drawer is closed and the supporting policy pulls it open by its handle",
            sigma=0.5,
            beta=None,
            main=PolicySpec((Primitive.PICK,), tool=Tool.SUCTION),
            support=PolicySpec(
                (Primitive.PRE_PUSH, Primitive.PUSH),
                rotations=1,
                pre_push_near_px=DRAWER_PRE_PUSH_NEAR_PX,
                push_max_px=DRAWER_PUSH_MAX_PX,
                push_min_px=DRAWER_PUSH_MIN_PX,
                push_inside_px=0,
            ),
            scene="drawer",
            reset="drawer",
            main_reach_limited=False,
            scene_every=1,
            main_steps=1500,
        ),
    )
}


# Which pixels each primitive may target (learning.masks.MaskConfig.flag_masks). Where a Push
# may end is narrowed in app.training.acting, which knows the fingers: on a line through an object.
PRIMITIVE_MASKS = {
    Primitive.PICK: "objects",
    Primitive.PLACE: "all",
    Primitive.PRE_PUSH: "near-objects",
    Primitive.PUSH: "all",
    Primitive.PRE_DRAG: "objects",
    Primitive.DRAG: "all",
}
# `train --action-masks paper`: the paper's action space, without the hand-made rules above
# (near objects and clear of them, push lines through objects, the jaws' room): the flags'
# sequencing, and grasps on what stands above the table (the anchor implementations' height
# threshold, MaskConfig.min_height_m), the jaws' and the cup's (Pre-Drag seals on what
# it drags); every other primitive anywhere.
_GRASPS = (Primitive.PICK, Primitive.PRE_DRAG)
PAPER_MASKS = {p: ("objects" if p in _GRASPS else "all") for p in Primitive}
ACTION_MASKS = ("engineered", "paper")
SUPPORT_GAMMA = 0.9  # two-step episodes: the pre-primitive's value is the act's, discounted
# The supporting policy learns from 300 transitions: a target network every 20 updates, lr
# 3e-4, 2 updates per transition; a finished episode's pre-primitive learns from what its act
# earned (gamma * r), not from max Q_target over a flat early map (docs/experiments.md).
SUPPORT_AGENT = AgentConfig(lr=3e-4, target_update_steps=20, return_target=True)
# A pushing policy sees the workspace edge as a wall (NetConfig.border_px); grasping
# supporting policies learnt slower with it and go without.
PUSH_BORDER_PX = 8
# A Push ends only on a line from the fingers through an object's core (eroded by 1 cm, so it
# does not graze a corner), and the network sees each pixel's distance from the centre
# (NetConfig.radial_plane): its pixels see 6 cm of the heightmap at the start
# (scripts/receptive_field.py; docs/experiments.md, "Block-Push").
PUSH_INSIDE_PX = 3


def check_masks(masks: str) -> None:
    if masks not in ACTION_MASKS:
        raise TaskError(f"unknown action masks {masks!r}; choose one of: {', '.join(ACTION_MASKS)}")


def mask_config(policy: PolicySpec, masks: str = "engineered", support: bool = False) -> MaskConfig:
    """Where one policy may act (learning.masks): one mask per state flag from the action
    space (`engineered` or the paper's), the jaws' room for a main that asks for it, and a
    supporting Push's height levels and push lines."""
    check_masks(masks)
    table = PRIMITIVE_MASKS if masks == "engineered" else PAPER_MASKS
    config = MaskConfig(flag_masks=tuple(table[p] for p in policy.primitives))
    if policy.jaw_clearance_m is not None and masks == "engineered":
        px, pads = Workspace().resolution_m, FingerGeometry()
        config = replace(
            config,
            jaw_clearance_m=policy.jaw_clearance_m,
            jaw_opening_px=PREGRASP_WIDTH_M / px,
            jaw_pad_length_px=pads.pad_length_m / px,
            jaw_pad_thickness_px=pads.pad_thickness_m / px,
            jaw_top_window_px=GRASP_TOP_RADIUS_PX,
        )
    if not support or Primitive.PUSH not in policy.primitives:
        return config
    if policy.skim_height_m is not None:  # a height to choose: part of the action space
        config = replace(config, level_heights_m=(PRE_PRIMITIVE_Z_M, policy.skim_height_m))
    if masks == "paper":
        return config
    inside = PUSH_INSIDE_PX if policy.push_inside_px is None else policy.push_inside_px
    config = replace(config, push_through_objects=True, push_inside_px=inside)
    if policy.pre_push_near_px is not None:
        config = replace(config, near_objects_px=policy.pre_push_near_px)
    if policy.push_max_px is not None:
        config = replace(config, push_max_px=policy.push_max_px)
    if policy.push_min_px is not None:
        config = replace(config, push_min_px=policy.push_min_px)
    return replace(config, push_through_centres=policy.push_through_centres)


def agent_config(
    policy: PolicySpec,
    gamma: float = 0.0,
    base: AgentConfig = AgentConfig(),
    masks: str = "engineered",
    support: bool = False,
) -> AgentConfig:
    """The agent of one policy: its rotation bins and 6-DOF heads, and its masks."""
    mask = mask_config(policy, masks, support)
    return replace(
        base,
        gamma=gamma,
        masks=mask,
        net=replace(
            base.net,
            rotations=policy.rotations,
            six_dof=policy.six_dof,
            radial_plane=base.net.radial_plane or policy.position_input,
            levels=mask.levels,
        ),
    )


def support_agent_config(policy: PolicySpec, masks: str = "engineered") -> AgentConfig:
    config = agent_config(policy, SUPPORT_GAMMA, SUPPORT_AGENT, masks, support=True)
    if Primitive.PUSH in policy.primitives or Primitive.DRAG in policy.primitives:
        # where a planar move should end depends on the walls and on the bin's centre
        config = replace(
            config, net=replace(config.net, border_px=PUSH_BORDER_PX, radial_plane=True)
        )
    if Primitive.PLACE in policy.primitives:  # so does where a Place puts the block down
        config = replace(config, net=replace(config.net, radial_plane=True))
    return config


def with_masks(config: AgentConfig, like: AgentConfig) -> AgentConfig:
    """`config` (a trained policy's) acting under the action masks of `like`."""
    return replace(config, masks=like.masks)


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise TaskError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None
