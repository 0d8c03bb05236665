"""Tasks as data: Tables II-IV of the paper (sigma, beta, primitives, discretisation)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from learning.agent import AgentConfig
from robot.fingers import PREGRASP_WIDTH_M, FingerGeometry
from robot.placement import PlacementRegion
from robot.types import Primitive
from robot.workspace import GRASP_TOP_RADIUS_PX, Workspace


PRE_PRIMITIVE_Z_M = 0.01  # Pre-Push / Pre-Drag fingertips 1 cm above the table: the descent stops on contact


class TaskError(ValueError):
    """An unknown task name or an inconsistent task definition."""


@dataclass(frozen=True)
class PolicySpec:
    """One policy's primitives (in sequence) and its action discretisation (Table IV)."""

    primitives: tuple[Primitive, ...]
    pixels: int = 128
    rotations: int = 16  # bins over [0, pi); non-grasping primitives use only (x, y)
    # A pushing policy's reach, in pixels (3.125 mm at 128 over 0.4 m); None: AgentConfig's.
    # How close to an object a Pre-Push lands, and how far a Push may go once it meets one.
    pre_push_near_px: int | None = None
    push_max_px: int | None = None
    push_through_centres: bool = False  # a Push's line passes within 1 cm of an object's centre
    # A second Pre-Push level: the fingertips this high above the table (a sweep over a
    # block's top, under what lies on it); the policy chooses the level with the pixel.
    sweep_height_m: float | None = None
    # Once frozen (stage 2, evaluation), a Pick only where both open jaw pads come down this
    # far below the grasp's top, clear of neighbours and walls (learning.jaw_clearance);
    # None: wherever the policy likes. Stage 1 always tries every grasp.
    jaw_clearance_m: float | None = None

    @property
    def planar_only(self) -> bool:
        return not any(p.is_grasping for p in self.primitives)

    def describe(self) -> str:
        acts = " -> ".join(p.value for p in self.primitives)
        space = f"xy {self.pixels}^2" + ("" if self.planar_only else f" x psi {self.rotations}")
        if self.pre_push_near_px is not None:
            space += f"; pre-push within {self.pre_push_near_px} px of an object"
        if self.push_max_px is not None:
            space += f"; push <= {self.push_max_px} px past it"
        if self.push_through_centres:
            space += "; push through its centre"
        if self.sweep_height_m is not None:
            space += (f"; pre-push at {PRE_PRIMITIVE_Z_M * 100:.0f} or "
                      f"{self.sweep_height_m * 100:.1f} cm (sweep)")
        if self.jaw_clearance_m is not None:
            space += (f"; once frozen, only where the jaws get {self.jaw_clearance_m * 100:.0f} cm "
                      "down clear of neighbours")
        return f"{acts} ({space})"


@dataclass(frozen=True)
class TaskSpec:
    name: str
    summary: str
    sigma: float  # Table III: the main policy acts while V^M(s) >= sigma
    beta: float | None  # Table II: bonus reward; None = value-based reward only
    bonus_condition: str | None
    main: PolicySpec
    support: PolicySpec
    scene: str  # scene generator of the sim backend
    reset: str  # autonomous reset routine (app.resets)
    region: PlacementRegion = PlacementRegion()  # where scenes and resets put objects
    success: str = "gripper"  # or "target-colour": side-camera colour filter on the held object
    bonus: str | None = None  # "support-pick": the supporting Pick held an object;
    #                           "main-pick": the main pick right after the supporting episode
    main_reach_limited: bool = True  # the scenario limits the main arm to the easy region
    scene_every: int | None = None  # resets ask for a fresh scene every N episodes
    eval_objects: str = "train"  # evaluate on the training or the held-out object set
    # Stage 1's picks. The block tasks' main policy is at >= 0.94 on reachable blocks from
    # step 250. Targeted-Pick's needs more before V^M tells a free target from a buried one
    # and the supporting policy, rewarded by it, learns: with 1,500 M-S-Equi stayed at M-Equi
    # (0.78 vs 0.76, 3 seeds), with 3,000 it reached 0.88 vs 0.77. With 5,000 (the paper
    # pre-trains 5k) it frees more buried targets: 30 buried test scenes per seed, same code,
    # calibrated sigma, 300 supporting steps: 20 / 18 / 23 picked against 13 / 13 / 23 with
    # the 3,000-pick mains (main alone 12 / 11 / 12 against 10 / 11 / 11).
    main_steps: int = 1500
    # Supporting episodes (pre -> act) in one task episode before the main policy acts
    # regardless. The paper caps none; the cap keeps a policy that cannot raise V^M from
    # pushing forever. One push brings a block into reach; a pile takes more
    # (TARGET_MAX_SUPPORT_EPISODES).
    max_support_episodes: int = 3


PICK_MAIN = PolicySpec((Primitive.PICK,))
# Block-Push brings one block into reach: its Pre-Push lands within 3 cm of the block and its
# Push travels at most 15 cm once it meets it (the band's far corner to the easy square is
# 13 cm). Without these its greedy pushes went from a wall up to 12 cm from the block to the
# far wall (seed 1: 0.80); with them they end near the centre. Five seeds, 300 steps: 0.92
# (0.97 / 0.93 / 0.97 / 0.83 / 0.90) against 0.92 (1.00 / 0.80 / 1.00 / 0.90 / 0.90): the
# mean is the same, the worst seed better, and no push crosses the whole bin (which on the
# real cell throws objects out). Targeted-Pick keeps the defaults: its pushes separate a
# pile, and either limit cost it (probe, seed 1: 0.77 with the cap, 0.80 with both, against
# 0.93; pre-push within 3 cm, seeds 0 / 1: 0.83 / 0.87 against 0.90 / 0.93).
# And its Push lines pass within 1 cm of the block's centre (push_through_centres), not
# anywhere through its 1 cm core: a line that met the 10 cm block near one end turned it off
# the fingers (seed 1's last failures). Same mains and scenes, 300 steps: 1.00 / 0.97 /
# 0.97 / 1.00 on seeds 1-4 against 0.93 / 0.93 / 0.87 / 0.90 (seed 0's main policy had
# collapsed, 0.00 either way; with app.handover's choice of its checkpoint, 0.97).
# Targeted-Pick's commonest failure: a distractor dropped on the target rides along when the
# pile is pushed at 1 cm, and the main policy's grasp then lifts it instead. A push 8 mm above
# the 3.5 cm target's top sweeps it off (scripted, from the simulator's pose of the target:
# on 19 and 20 such test scenes the main policy then picked 11 and 14 targets, against 6 and
# 2 without); so its supporting policy may also pre-push at that height.
TARGET_SWEEP_HEIGHT_M = 0.043
# Its main policy's confident picks that came up empty: a pad of the open jaws landed on a
# neighbour and the descent stopped there. So the frozen main policy (stage 2, evaluation)
# picks only where the jaws have room: both pads at least 1 cm (half the grasp depth) below
# the grasp's top (learning.jaw_clearance). Stage 1 tries every grasp: mains that learnt
# under the check were confident on buried scenes (0.5-1.9 supporting primitives per
# episode against 1.1-2.3) and M-S-Equi fell to 0.87, against 0.96 with mains that learnt
# without it (3 seeds, 5,000 picks, 30 scenes each; README, "Targeted-Pick").
TARGET_JAW_CLEARANCE_M = 0.01
# A buried target takes several pushes. Supporting policies trained under a cap of 3, then
# evaluated on 300 test scenes (3 seeds, 100 each) with caps 3 / 6 / 12 / 20: 276 / 284 /
# 288 / 288 targets picked. Under 20 the successes used up to 19 supporting episodes (279 of
# 288 at most 8); under 12, 7 of seed 1's 9 failures were confident hand-overs, not the cap.
# Trained under 12 as well (`train` + `eval`, the same mains and scenes): 98 / 98 / 97 picked
# against 97 / 83 / 96 trained and evaluated under 3; the main policy alone 83 / 67 / 71.
# The learning curve under 12, 100 scenes per seed: 0.99 against 0.79; on 50 buried and 50
# apart scenes per seed, 0.98 against 0.71 (README, "Targeted-Pick").
TARGET_MAX_SUPPORT_EPISODES = 12
BLOCK_PRE_PUSH_NEAR_PX = 10
BLOCK_PUSH_MAX_PX = 48

TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec(
            name="block-pick",
            summary="pick one block; half the time it lies outside the main arm's reach and "
                    "the supporting policy picks and re-places it",
            sigma=0.5, beta=0.05, bonus_condition="pick success", bonus="support-pick",
            main=PICK_MAIN,
            support=PolicySpec((Primitive.PICK, Primitive.PLACE)),
            scene="single-block", reset="block-centroid",
        ),
        TaskSpec(
            name="block-push",
            summary="pick one block; out of reach, the supporting policy pushes it back",
            sigma=0.5, beta=0.05, bonus_condition="pick success", bonus="main-pick",
            main=PICK_MAIN,
            support=PolicySpec((Primitive.PRE_PUSH, Primitive.PUSH), rotations=1,
                               pre_push_near_px=BLOCK_PRE_PUSH_NEAR_PX,
                               push_max_px=BLOCK_PUSH_MAX_PX, push_through_centres=True),
            scene="single-block", reset="block-centroid",
        ),
        TaskSpec(
            name="targeted-pick",
            summary="pick the red target block among distractors; half the time it is "
                    "buried among them and the supporting policy pushes it free",
            sigma=0.7, beta=None, bonus_condition=None,
            main=replace(PICK_MAIN, jaw_clearance_m=TARGET_JAW_CLEARANCE_M),
            support=PolicySpec((Primitive.PRE_PUSH, Primitive.PUSH), rotations=1,
                               sweep_height_m=TARGET_SWEEP_HEIGHT_M),
            scene="target-clutter", reset="place-held", success="target-colour",
            main_reach_limited=False, scene_every=6, eval_objects="test", main_steps=5000,
            max_support_episodes=TARGET_MAX_SUPPORT_EPISODES,
        ),
    )
}


# Which pixels each primitive may target (learning.agent.AgentConfig.flag_masks).
# A push starts beside an object and may end anywhere on the heightmap: ending it within 6 cm
# of the object (the earlier "near-objects") capped how far one push could move a block, and
# Block-Push's supporting policy did not learn in 300 steps (0.47 declutter). Where on the
# heightmap is narrowed in app.acting, which knows the fingers: on a line through an object
# (PUSH_INSIDE_PX below), for Block-Push at most 15 cm past it (BLOCK_PUSH_MAX_PX).
PRIMITIVE_MASKS = {Primitive.PICK: "objects", Primitive.PLACE: "all",
                   Primitive.PRE_PUSH: "near-objects", Primitive.PUSH: "all",
                   Primitive.PRE_DRAG: "objects", Primitive.DRAG: "all"}
SUPPORT_GAMMA = 0.9  # two-step episodes: the pre-primitive's value is the act's, discounted
# The supporting policy learns from 300 transitions: its target network follows every 20
# updates (every 100 would refresh it 3 times in a session) and it steps faster (lr 3e-4),
# with 2 updates per transition (RunConfig.support_updates_per_step).
# A finished episode's pre-primitive learns from what its act earned (gamma * r), not from
# gamma * max Q_target over the act's 16k endpoints: early on that map is a flat blob near the
# mean reward (~0.05) whose max says nothing about where the fingers went, and Block-Push's
# pre-pushes drifted to the inward side of the block. With the return as target they moved to
# the wall side (probe, seeds 0 and 1: +7 cm outward instead of -12 cm, declutter 0.90 and 0.67
# against 0.57 and 0.63). The target network still serves unfinished episodes.
SUPPORT_AGENT = AgentConfig(lr=3e-4, target_update_steps=20, return_target=True)
# A pushing policy sees the workspace edge as a wall (NetConfig.border_px): with it, Block-Push's
# supporting policy learnt to pre-push between the block and the wall, without it on either
# side (probe, seeds 0 and 1: 14 and 20 successful training pushes of 150 instead of 8 and 6).
# Pick -> Place learnt slower with it (Block-Pick at 1.00 from step 300 on 2 of 3 seeds,
# against from step 100 on all 3 without), so grasping supporting policies go without.
PUSH_BORDER_PX = 8
# And a push ends only where it moves something, near the centre if it can: a Push may end
# only on a line from the fingers through an object's core (eroded by 1 cm, so that the
# push does not graze a corner and spin the block off the fingers; learning.push_lines), and
# the network sees each pixel's distance from the workspace centre (NetConfig.radial_plane).
# Its pixels see 6 cm of the heightmap at the start (scripts/receptive_field.py): alone, it
# could tell neither which endpoints miss the block nor where the centre is, and its greedy
# pushes went wherever a flat map peaked. Probe, Block-Push seeds 0 / 1 / 3 / 4, 300 steps:
# see README ("Block-Push").
PUSH_INSIDE_PX = 3


def agent_config(policy: PolicySpec, gamma: float = 0.0, base: AgentConfig = AgentConfig()
                 ) -> AgentConfig:
    """The agent of one policy: its rotation bins, one action mask per state flag."""
    config = replace(base, gamma=gamma,
                     flag_masks=tuple(PRIMITIVE_MASKS[p] for p in policy.primitives),
                     net=replace(base.net, rotations=policy.rotations))
    if policy.jaw_clearance_m is not None:
        px, pads = Workspace().resolution_m, FingerGeometry()
        config = replace(config, jaw_clearance_m=policy.jaw_clearance_m,
                         jaw_opening_px=PREGRASP_WIDTH_M / px,
                         jaw_pad_length_px=pads.pad_length_m / px,
                         jaw_pad_thickness_px=pads.pad_thickness_m / px,
                         jaw_top_window_px=GRASP_TOP_RADIUS_PX)
    return config


def support_agent_config(policy: PolicySpec) -> AgentConfig:
    config = agent_config(policy, SUPPORT_GAMMA, SUPPORT_AGENT)
    if Primitive.PUSH in policy.primitives:
        config = replace(config, push_through_objects=True, push_inside_px=PUSH_INSIDE_PX,
                         net=replace(config.net, border_px=PUSH_BORDER_PX, radial_plane=True))
        if policy.pre_push_near_px is not None:
            config = replace(config, near_objects_px=policy.pre_push_near_px)
        if policy.push_max_px is not None:
            config = replace(config, push_max_px=policy.push_max_px)
        config = replace(config, push_through_centres=policy.push_through_centres)
        if policy.sweep_height_m is not None:
            config = replace(config, level_heights_m=(PRE_PRIMITIVE_Z_M, policy.sweep_height_m),
                             net=replace(config.net, levels=2))
    return config


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise TaskError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None
