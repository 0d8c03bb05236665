"""From a policy's decision to a primitive on the arm, and from its result to the next
observation (paper Table I): the one place that knows primitive sequencing and state flags.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, replace

import numpy as np

from app.domains.tasks import PRE_PRIMITIVE_Z_M, PolicySpec
from app.training.learner import Learner
from learning.agent import AgentConfig, ASRAgent, Decision
from learning.masks.action_masks import push_ends
from learning.replay import Transition
from learning.selector import RepeatGuard
from learning.six_dof import SixDofConfig
from robot.fingers import (
    DEFAULT_HELD_Z_M,
    GRASP_POINT_ABOVE_TIP_M,
    RELEASE_CLEARANCE_M,
    draw_fingers,
    grasp_z,
)
from robot.interfaces import Arm, Cell
from robot.suction import SUCTION_TOP_RADIUS_PX, draw_cup, suction_z
from robot.types import Pose, Primitive, PrimitiveResult, Tool


@dataclass(frozen=True)
class Observation:
    """What a policy sees: `heightmap` (with the fingers drawn in after a pre-primitive) and
    the state flag; `scene` is the last real camera heightmap, which V^M is computed on."""

    heightmap: np.ndarray
    flag: int
    scene: np.ndarray
    held_z_m: float | None = None  # TCP height of the grasp that holds an object, if any


def observe(cell: Cell) -> Observation:
    hm = cell.heightmap()
    return Observation(hm, 0, hm)


def primitive_for(spec: PolicySpec, flag: int) -> Primitive:
    """The flag sequences a policy's primitives: flag 0 -> first, flag 1 -> second."""
    return spec.primitives[min(flag, len(spec.primitives) - 1)]


def pose_for(
    primitive: Primitive,
    decision: Decision,
    obs: Observation,
    cell: Cell,
    arm: Arm,
    rotations: int,
    level_heights_m: tuple[float, ...] = (),
    tool: Tool = Tool.JAWS,
    six_dof: SixDofConfig | None = None,
) -> Pose:
    """`level_heights_m`: a planar policy's pre-primitive heights (MaskConfig's), indexed by
    the decision's level; `tool`: the gripper that acts (a cup picks on the top itself);
    `six_dof`: a 6-DOF grasp's bins, whose z and tilts are the decision's own."""
    ws = cell.workspace
    row, col = decision.pixel
    x, y = ws.pixel_to_world(row, col)
    yaw = ws.yaw_from_bin(decision.rotation_bin, rotations) if rotations > 1 else 0.0
    if primitive is Primitive.PICK and six_dof is not None:
        grasp_point = Pose(
            x,
            y,
            six_dof.z_m(decision.z_bin),
            yaw,
            six_dof.tilt_rad(decision.phi_bin),
            six_dof.tilt_rad(decision.theta_bin),
        )
        tip = grasp_point.backed_off(-GRASP_POINT_ABOVE_TIP_M)
        # a tilt at the heightmap's edge may put the tips a few mm past it: keep them inside
        return replace(tip, x_m=ws.clamp_x(tip.x_m), y_m=ws.clamp_y(tip.y_m))
    if primitive is Primitive.PICK and tool is Tool.SUCTION:
        top = ws.grasp_height(obs.scene, row, col, radius_px=SUCTION_TOP_RADIUS_PX)
        return Pose(x, y, suction_z(top), yaw)
    if primitive is Primitive.PICK:
        return Pose(x, y, grasp_z(ws.grasp_height(obs.scene, row, col)), yaw)
    if primitive is Primitive.PLACE:
        held = obs.held_z_m if obs.held_z_m is not None else DEFAULT_HELD_Z_M
        return Pose(
            x,
            y,
            min(
                ws.grasp_height(obs.scene, row, col, radius_px=8) + held + RELEASE_CLEARANCE_M,
                ws.height_m,
            ),
            yaw,
        )
    if primitive in (Primitive.PRE_PUSH, Primitive.PRE_DRAG):
        z = level_heights_m[decision.level] if level_heights_m else PRE_PRIMITIVE_Z_M
        return Pose(x, y, ws.table_z_m + z, yaw)
    # Push, Drag: planar, at the height and yaw where the pre-primitive left the arm
    tcp = arm.tcp_pose()
    return Pose(x, y, min(max(tcp.z_m, ws.table_z_m), ws.height_m), tcp.yaw_rad)


@dataclass(frozen=True)
class Step:
    primitive: Primitive
    decision: Decision
    pose: Pose
    result: PrimitiveResult
    before: Observation
    after: Observation
    compute_s: float

    @property
    def ends_sequence(self) -> bool:
        """Place, Push and Drag clear the flag; a Pick either holds (flag 1) or failed."""
        return self.primitive in (Primitive.PLACE, Primitive.PUSH, Primitive.DRAG)

    @property
    def missed(self) -> bool:
        """A pre-primitive that left the flag at 0 (a Pre-Drag that touched nothing): it
        changed nothing, and the retry that follows is a new supporting episode."""
        return self.primitive in (Primitive.PRE_PUSH, Primitive.PRE_DRAG) and self.after.flag == 0


def next_observation(
    primitive: Primitive,
    result: PrimitiveResult,
    pose: Pose,
    before: Observation,
    cell: Cell,
    arm: Arm,
) -> Observation:
    """Table I: the resulting state of each primitive."""
    if primitive is Primitive.PICK:
        hm = cell.heightmap()
        held = cell.gripper.object_detected()  # now, at home (it may have slipped or stuck)
        return Observation(hm, int(held), hm, pose.z_m if held else None)
    if primitive in (Primitive.PRE_PUSH, Primitive.PRE_DRAG):
        if not result.completed:
            return replace(before, flag=0)
        if arm.tool is Tool.SUCTION:
            drawn = draw_cup(before.scene, cell.workspace, arm.tcp_pose())
        else:
            drawn = draw_fingers(
                before.scene, cell.workspace, arm.tcp_pose(), cell.gripper.width_m()
            )
        flag = 1 if primitive is Primitive.PRE_PUSH else int(result.contact)
        return Observation(drawn, flag, before.scene)
    hm = cell.heightmap()  # Place, Push, Drag end at home: the camera sees the scene
    return Observation(hm, 0, hm)


def six_dof_grasp(step: Step) -> tuple[float, float, float] | None:
    """A 6-DOF grasp's fingertip height and tilts as executed (StepEvent.grasp_6dof)."""
    if step.decision.q3 is None:
        return None
    return step.pose.z_m, step.pose.phi_rad, step.pose.theta_rad


def primitive_code(primitive: Primitive) -> int:
    """What a transition stores of its primitive (learning/ knows no robot types): 1 + its
    place in Table I's order; 0 is a journal written before transitions carried it."""
    return list(Primitive).index(primitive) + 1


def transition(step: Step, reward: float, done: bool) -> Transition:
    """A supporting transition: the observation before, the executed action, the one after."""
    before, after, d = step.before, step.after, step.decision
    return Transition(
        heightmap=before.heightmap,
        flag=before.flag,
        pixel=d.pixel,
        action_bin=d.action_bin,
        reward=reward,
        next_heightmap=after.heightmap,
        next_flag=after.flag,
        done=done,
        primitive=primitive_code(step.primitive),
        pose_bins=d.pose_bins,
    )


def pick_transition(step: Step, reward: float) -> Transition:
    """A main-policy pick: the episode ends with it (bandit), so its next state is unused and
    stored as the state before (nothing is learnt from it)."""
    return transition(replace(step, after=step.before), reward, done=True)


def decide(
    agent: ASRAgent,
    spec: PolicySpec,
    obs: Observation,
    cell: Cell,
    arm: Arm,
    epsilon: float,
    guard: RepeatGuard | None = None,
) -> tuple[Primitive, Decision]:
    """The primitive the flag calls for and the agent's choice of where. With a `guard`, a
    first primitive (flag 0) avoids the spots already tried on this same scene, and is
    recorded; a Push may end only where the agent's push mask allows."""
    guarded = guard is not None and obs.flag == 0
    avoid = guard.avoid(obs.heightmap) if guarded else None
    primitive = primitive_for(spec, obs.flag)
    if primitive is Primitive.PUSH and agent.config.masks.push_through_objects:
        tcp = arm.tcp_pose()  # where the Pre-Push left the fingers
        ends = push_ends(
            agent.config.masks,
            obs.scene,
            cell.workspace.world_to_pixel(tcp.x_m, tcp.y_m),
            tcp.z_m - cell.workspace.table_z_m,
        )
        avoid = ~ends if avoid is None else avoid | ~ends
    decision = agent.act(obs.heightmap, obs.flag, epsilon, avoid)
    if guarded:
        guard.record(obs.heightmap, decision.pixel)
    return primitive, decision


def execute(
    primitive: Primitive,
    decision: Decision,
    obs: Observation,
    cell: Cell,
    arm: Arm,
    spec: PolicySpec,
    config: AgentConfig,
    compute_s: float = 0.0,
) -> Step:
    """The decision as a pose, run on the arm; then the observation Table I says follows."""
    pose = pose_for(
        primitive,
        decision,
        obs,
        cell,
        arm,
        spec.rotations,
        config.masks.level_heights_m,
        spec.tool,
        config.net.six_dof,  # the run's own agent: a run from before 6-DOF grasps picks upright
    )
    result = arm.execute(primitive, pose, spec.tool)
    after = next_observation(primitive, result, pose, obs, cell, arm)
    return Step(primitive, decision, pose, result, obs, after, compute_s)


def act(
    agent: ASRAgent,
    spec: PolicySpec,
    obs: Observation,
    cell: Cell,
    arm: Arm,
    epsilon: float,
    learner: Learner | None = None,
    guard: RepeatGuard | None = None,
) -> Step:
    """Decide, then execute. With the agent's `learner`, the decision waits for the updates
    in flight and the owed ones run while the arm moves. `compute_s` is the critical path:
    the wait, the decision and the learner's hand-off."""
    t0 = time.perf_counter()
    if learner is not None:
        learner.wait()  # decide on weights no update is writing
    primitive, decision = decide(agent, spec, obs, cell, arm, epsilon, guard)
    with learner.updating_during_motion() if learner is not None else nullcontext():
        return execute(
            primitive, decision, obs, cell, arm, spec, agent.config, time.perf_counter() - t0
        )
