"""The real cell's backend against protocol-level fakes: the cell file, the Robotiq socket,
ur_rtde-like interfaces (protective stops, a stop storm, an unreachable controller), Zivid
clouds through the hand-eye transform and the one projection, the OpenCV side camera."""

import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from robot.cell_file import CellFileError, load_cell_file
from robot.types import Pose, RobotError, WorkspaceError
from robot.ur5e.arm import LinkLost, MotionAborted, ProtectiveStop, UR5eArm
from robot.ur5e.cameras import CameraError, OpenCVSideCamera, ZividCamera, cloud_to_base
from robot.ur5e.poses import from_ur, to_ur
from robot.ur5e.robotiq import GripperError, RobotiqGripper
from robot.workspace import Workspace
from tests.fakes.plant import Robot, fake_zivid_module, forward_kinematics, rtde_fakes
from tests.fakes.robotiq import FakeRobotiqServer

REPO = Path(__file__).resolve().parents[2]
HAND_EYE = np.array(
    [[0.0, -1.0, 0.0, 0.50], [-1.0, 0.0, 0.0, 0.00], [0.0, 0.0, -1.0, 1.10], [0.0, 0.0, 0.0, 1.0]]
)  # camera 1.1 m above the base, looking down


def write_cell(tmp_path, **changes) -> Path:
    """cell.example.toml with an inline hand-eye, the fake gripper's port and `changes`
    ("section.key": value, or None to delete the line)."""
    text = (REPO / "cell.example.toml").read_text()
    text = text.replace(
        'hand_eye = "hand_eye.npy"', "hand_eye = " + str([list(map(float, r)) for r in HAND_EYE])
    )
    (tmp_path / "zivid_settings.yml").write_text("__version__: 1\n")
    lines, section = [], None
    for line in text.splitlines():  # replace or delete the keys that are there
        s = line.strip()
        if s.startswith("["):
            section = s.split("]")[0][1:]
        key = s.split("=")[0].strip() if "=" in s and not s.startswith("#") else None
        if key and f"{section}.{key}" in changes:
            value = changes.pop(f"{section}.{key}")
            if value is None:
                continue
            line = f"{key} = {value}"
        lines.append(line)
    for full, value in changes.items():  # add the others after their section's header
        section, key = full.split(".", 1)
        at = lines.index(next(line for line in lines if line.startswith(f"[{section}]")))
        lines.insert(at + 1, f"{key} = {value}")
    path = tmp_path / "cell.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


# -- the cell file ------------------------------------------------------------------------------
def test_the_example_cell_file_loads(tmp_path):
    cell = load_cell_file(write_cell(tmp_path))
    assert cell.arm.ip == "192.168.1.10" and cell.gripper.host == "192.168.1.10"
    assert cell.arm.speed_mps == 0.10 and cell.gripper.port == 63352
    assert np.allclose(cell.depth_camera.hand_eye, HAND_EYE) and cell.side_camera.device == 0
    assert cell.depth_camera.settings_file == (tmp_path / "zivid_settings.yml").resolve()


@pytest.mark.parametrize(
    "changes,needles",
    [
        ({"robot.ip": None}, ["[robot] ip is missing"]),
        (
            {"robot.speed_mps": 2.0, "gripper.force": 300},
            [
                "[robot] speed_mps must be a number within [0.005, 0.5] (got 2.0)",
                "[gripper] force must be an integer within [0, 255] (got 300)",
            ],
        ),
        (
            {"robot.home_joints": "[0.1, 0.2]"},
            ["[robot] home_joints must be a list of 6 numbers (got [0.1, 0.2])"],
        ),
        (
            {"robot.sped_mps": 0.05},
            ["[robot] sped_mps: unknown key (did you mean [robot] speed_mps?)"],
        ),
        ({"robot.speed_mps": '"fast"'}, ["[robot] speed_mps must be a number within"]),
        ({"gripper.port": '"63352"'}, ["[gripper] port must be an integer within [1, 65535]"]),
        ({"robot.speed_mps": "nan"}, ["[robot] speed_mps must be a number within"]),
        (
            {"depth_camera.hand_eye": "[[1, 0], [0, 1]]"},
            ["[depth_camera] hand_eye must be a finite 4 x 4 matrix"],
        ),
        (
            {
                "depth_camera.hand_eye": str(
                    [[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
                )
            },
            ["[depth_camera] hand_eye is not a rigid transform"],
        ),
        (
            {"side_camera.device": "true"},
            ["[side_camera] device must be an integer >= 0 or a non-empty string (got True)"],
        ),
        (
            {"robot.ip": '"localhost:80"', "gripper.host": '"http://10.0.0.2"'},
            [
                "[robot] ip: 'localhost:80' is neither an IP address nor a hostname",
                "[gripper] host: 'http://10.0.0.2' is neither an IP address nor a hostname",
            ],
        ),
        ({"robot.ip": '"192.168.1"'}, ["[robot] ip: '192.168.1' is neither an IP address"]),
        (
            {"workspace.table_z_m": None, "robot.max_protective_stops": 0.5},
            ["[workspace] table_z_m is missing", "[robot] max_protective_stops must be an integer"],
        ),
    ],
)
def test_bad_cell_files_name_every_bad_field(tmp_path, changes, needles):
    with pytest.raises(CellFileError) as err:
        load_cell_file(write_cell(tmp_path, **changes))
    message = str(err.value)
    assert all(n in message for n in needles), message
    assert "\n" not in message


def test_unreadable_cell_files(tmp_path):
    with pytest.raises(CellFileError, match="not found"):
        load_cell_file(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("[robot\nip=")
    with pytest.raises(CellFileError, match="is not valid TOML"):
        load_cell_file(tmp_path / "bad.toml")


# -- poses ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("yaw", [0.0, 0.7, -1.2, math.pi / 2])
def test_ur_pose_round_trip_points_the_tool_down(yaw):
    pose = Pose(0.45, -0.1, 0.03, yaw)
    ur = to_ur(pose, table_z_m=0.12)
    assert ur[2] == pytest.approx(0.15)
    back = from_ur(ur, 0.12)
    assert (back.x_m, back.y_m, back.z_m) == pytest.approx((0.45, -0.1, 0.03))
    assert math.remainder(back.yaw_rad - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_typos_and_wrong_tables_are_refused_in_one_line(tmp_path):
    text = write_cell(tmp_path).read_text()
    cases = {
        text.replace("[colour]", "[color]"): "[color]: unknown table (did you mean [colour]?)",
        "colour = 5\n" + text.replace("[colour]", "[spare]"): "[colour] must be a table (got 5)",
        text.replace(
            "[gripper]", "[gripper]\nhots = 1"
        ): "[gripper] hots: unknown key (did you mean [gripper] host?)",
    }
    for bad, needle in cases.items():
        (tmp_path / "bad.toml").write_text(bad)
        with pytest.raises(CellFileError) as err:
            load_cell_file(tmp_path / "bad.toml")
        assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_a_cell_file_without_hand_eye_loads_for_commissioning(tmp_path):
    text = (REPO / "cell.example.toml").read_text()  # names hand_eye.npy, not written yet
    (tmp_path / "cell.toml").write_text(text)
    cell = load_cell_file(tmp_path / "cell.toml")
    assert cell.depth_camera.hand_eye is None
    assert cell.depth_camera.hand_eye_file == (tmp_path / "hand_eye.npy").resolve()
    with pytest.raises(CellFileError, match="hand_eye is missing .*calibrate hand-eye"):
        cell.depth_camera.require_hand_eye()
    (tmp_path / "cell.toml").write_text(text.replace('hand_eye = "hand_eye.npy"', ""))
    assert load_cell_file(tmp_path / "cell.toml").depth_camera.hand_eye_file is None


# -- Robotiq socket: a fake that behaves like the gripper (tests/fakes/robotiq.py) --------------
@pytest.fixture
def robotiq():
    server = FakeRobotiqServer(object_width_m=0.05)
    yield server
    server.close()


@pytest.mark.parametrize("latency_s", [0.0, 0.05, 0.2])
def test_close_returns_only_after_the_jaws_stopped_on_the_object(latency_s):
    server = FakeRobotiqServer(object_width_m=0.05, latency_s=latency_s, stroke_s=0.8)
    try:
        g = RobotiqGripper("127.0.0.1", server.port, timeout_s=3.0)
        g.activate()
        assert server.commands[:4] == ["GET STA", "SET ACT 0", "GET STA", "SET ACT 1"]
        t0 = time.monotonic()
        assert g.open() == 3  # already open: arrives at once, after the registration
        assert g.width_m() == pytest.approx(0.14)
        t0 = time.monotonic()
        assert g.close_jaws() == 2  # stopped on the object while closing
        stroke_s = 0.8 * (255 - 91) / 255  # 140 mm -> 50 mm of the 0.8 s full stroke
        assert time.monotonic() - t0 >= latency_s + stroke_s
        assert g.object_detected()
        assert g.width_m() == pytest.approx(0.05, abs=0.001)
        t0 = time.monotonic()
        assert g.open() == 3
        assert time.monotonic() - t0 >= latency_s + stroke_s
        assert g.width_m() == pytest.approx(0.14)
        g.close()
    finally:
        server.close()


def test_the_replies_are_bare_and_a_terminator_is_tolerated():
    for terminator in (b"", b"\n", b"\r\n"):
        server = FakeRobotiqServer(terminator=terminator, sta=3)
        try:
            g = RobotiqGripper("127.0.0.1", server.port, timeout_s=1.0)
            assert g.get("STA") == 3 and g.get("POS") == 0 and g.get("PRE") == 0
            assert g.command("SET GTO 1") == "ack"
            g.close()
        finally:
            server.close()


def test_a_previous_moves_status_is_not_taken_for_this_one():
    """Until PRE echoes the new request, OBJ still reads 3 from the last move: the driver that
    polled OBJ at once would return before the jaws even started closing."""
    server = FakeRobotiqServer(object_width_m=0.05, latency_s=0.15, stroke_s=0.3)
    try:
        g = RobotiqGripper("127.0.0.1", server.port, timeout_s=2.0)
        g.activate()
        g.open()
        g._set("SET POS 255 SPE 255 FOR 100")
        g._set("SET GTO 1")
        assert g.get("OBJ") == 3 and g.get("PRE") == 0  # stale: the open's status
        assert g.move(0.0) == 2  # the same request again: waits for the echo, then the stop
        assert g.object_detected()
        g.close()
    finally:
        server.close()


def test_activation_resets_a_faulted_gripper_and_names_a_lasting_fault():
    server = FakeRobotiqServer(sta=3, flt=14)  # active, but an overcurrent fault latched
    try:
        g = RobotiqGripper("127.0.0.1", server.port, timeout_s=0.5)
        g.activate()
        assert "SET ACT 0" in server.commands and server.flt == 0 and server.sta == 3
        server.persistent_fault = 13
        server.flt = 13
        with pytest.raises(GripperError, match="fault 0x0d: activation fault"):
            g.activate()
        g.close()
    finally:
        server.close()


def test_a_move_before_activation_times_out_with_the_fault_code():
    server = FakeRobotiqServer()  # powered up, never activated (STA 0)
    try:
        g = RobotiqGripper("127.0.0.1", server.port, timeout_s=0.3)
        with pytest.raises(GripperError, match="within 0.3 s .*fault 0x07: the activation bit"):
            g.close_jaws()
        g.close()
    finally:
        server.close()


def test_gripper_timeouts_and_reconnects(robotiq):
    g = RobotiqGripper("127.0.0.1", robotiq.port, timeout_s=0.3)
    g.activate()
    robotiq.drop_after = len(robotiq.commands)  # the next command's connection drops
    assert g.close_jaws() == 2  # re-connected once and carried on
    robotiq.delay_s = 0.6
    t0 = time.monotonic()
    with pytest.raises(GripperError, match="did not answer 'GET OBJ' within 0.3 s"):
        g.object_detected()
    assert time.monotonic() - t0 < 2.0
    robotiq.delay_s = 0.0
    robotiq.close()
    g.close()
    with pytest.raises(GripperError, match="no Robotiq gripper at 127.0.0.1"):
        RobotiqGripper("127.0.0.1", robotiq.port, timeout_s=0.5).connect()


# -- the arm with fake ur_rtde interfaces --------------------------------------------------------
def _arm(tmp_path, robot, gripper_server, speed_scale=1.0, **changes):
    cell = load_cell_file(write_cell(tmp_path, **changes))
    gripper = RobotiqGripper("127.0.0.1", gripper_server.port, timeout_s=2.0)
    gripper.activate()
    rtde = rtde_fakes(robot)
    arm = UR5eArm(
        Workspace(),
        cell.arm,
        0.0,
        rtde.control,
        rtde.receive,
        rtde.dashboard,
        gripper,
        speed_scale=speed_scale,
        clock=robot.clock,
        sleep=robot.clock.sleep,
    )
    return arm, rtde


@pytest.fixture
def bare(tmp_path, robotiq):
    """An arm on a fake controller without a physics plant, and that controller."""
    robot = Robot(plant=None)
    arm, _ = _arm(tmp_path, robot, robotiq)
    return arm, robot


def test_nan_and_out_of_box_poses_are_refused_before_anything_moves(bare):
    arm, robot = bare
    for pose in (
        Pose(math.nan, 0.0, 0.05),
        Pose(0.5, 0.0, math.inf),
        Pose(0.95, 0.0, 0.05),
        Pose(0.5, 0.0, 0.5),
    ):
        with pytest.raises(WorkspaceError, match="refused pose"):
            arm.pick(pose)
    robot.unsafe_above_z_m = 0.05  # the controller's own limits refuse the approach point
    with pytest.raises(WorkspaceError, match="safety limits"):
        arm.pre_push(Pose(0.5, 0.0, 0.01))
    assert robot.moves == 0


@pytest.mark.parametrize("tilts", [(0.2, -0.25), (-0.5, 0.1), (0.0, 0.6)])
def test_ur_pose_round_trip_keeps_a_6dof_grasp_s_tilts(tilts):
    pose = Pose(0.45, -0.1, 0.03, 2.8, *tilts)
    back = from_ur(to_ur(pose, table_z_m=0.12), 0.12)
    assert (back.phi_rad, back.theta_rad) == pytest.approx(tilts, abs=1e-9)
    assert back.rotation() == pytest.approx(pose.rotation(), abs=1e-9)
    tool_z = cv2.Rodrigues(np.array(to_ur(pose, 0.12)[3:]))[0][:, 2]
    assert tool_z == pytest.approx(-pose.rotation()[:, 2])  # the UR tool's z points down it


def test_a_tilted_pick_goes_in_and_out_along_the_tool_s_axis(bare):
    arm, robot = bare
    targets = []
    move = robot.move
    robot.move = lambda target, speed: targets.append(list(target)) or move(target, speed)
    pose = Pose(0.5, 0.0, 0.03, 0.3, 0.25, -0.2)
    arm.pick(pose)
    above = to_ur(pose.backed_off(arm.s.approach_m), arm.table_z_m)
    assert targets[:3] == [
        pytest.approx(above),
        pytest.approx(to_ur(pose, arm.table_z_m)),
        pytest.approx(above),
    ]
    offset = np.subtract(above[:3], targets[1][:3])
    assert offset == pytest.approx(arm.s.approach_m * pose.rotation()[:, 2])  # up the axis
    assert offset[:2] != pytest.approx([0.0, 0.0], abs=0.01)  # not straight up


def test_a_tilt_beyond_45_degrees_is_refused_before_anything_moves(bare):
    arm, robot = bare
    with pytest.raises(WorkspaceError, match="tilted by more than 45 degrees"):
        arm.pick(Pose(0.5, 0.0, 0.05, 0.0, 0.0, 0.9))
    assert robot.moves == 0


def test_pick_with_an_object_that_slips_after_the_lift(bare, robotiq):
    arm, robot = bare
    held = arm.pick(Pose(0.5, 0.0, 0.02, 0.3))
    assert held.completed and held.object_detected
    assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)  # back home
    robotiq.slip_after_gets = 0  # the next OBJ query (the re-check after lifting) sees it gone
    robotiq.obj = 3
    slipped = arm.pick(Pose(0.5, 0.0, 0.02, 0.3))
    assert slipped.completed and not slipped.object_detected


def test_a_protective_stop_mid_push_is_waited_out_unlocked_and_retried(bare):
    arm, robot = bare
    arm.pre_push(Pose(0.5, 0.0, 0.01))
    robot.stop_on_moves = {robot.moves + 1}  # the push itself hits something
    result = arm.push(Pose(0.55, 0.05, 0.01))
    assert result.completed
    assert robot.unlocks == 1 and robot.reuploads == 1 and robot.refused_unlocks == 0
    assert max(robot.clock.slept) >= 5.0  # the dashboard refuses an unlock within 5 s
    assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)


def _tool_in_force(robot, arm):
    """Every move ran with the cell file's TCP and payload."""
    tcp, kg = tuple(arm.s.tcp), arm.s.payload_kg
    wrong = [
        k
        for k, (t, p) in enumerate(zip(robot.tcp_at_moves, robot.payload_at_moves, strict=True))
        if not np.allclose(t, tcp) or abs(p - kg) > 1e-9
    ]
    return wrong


def test_after_a_protective_stop_every_move_runs_with_the_cell_file_s_tcp_and_payload(bare):
    """The stop's re-uploaded script starts with the installation's TCP (the bare flange, 232
    mm short of the fingertips) and payload: they are set again and read back first."""
    arm, robot = bare
    robot.stop_on_moves = {2}
    assert arm.pick(Pose(0.5, 0.0, 0.02)).completed
    assert robot.reuploads == 1 and len(robot.tcp_at_moves) > 3
    assert _tool_in_force(robot, arm) == []


def test_a_tool_the_controller_does_not_keep_is_one_line(bare, monkeypatch):
    arm, robot = bare
    robot.stop_on_moves = {1}
    monkeypatch.setattr(type(arm.control), "setTcp", lambda self, tcp: True)  # ignored
    with pytest.raises(RobotError, match=r"runs with TCP \[0.0, 0.0, 0.0.*check the installation"):
        arm.pre_push(Pose(0.5, 0.0, 0.01))


def test_a_refused_unlock_is_retried_then_said_in_one_line(bare, monkeypatch):
    arm, robot = bare
    dashboard = type(arm.dashboard)
    original = dashboard.unlockProtectiveStop
    refusals = iter([True])  # the first try is refused, as within 5 s of the stop

    def once_refused(self):
        if next(refusals, False):
            raise RuntimeError("Unlock protective stop failure: Cannot unlock protective stop")
        return original(self)

    monkeypatch.setattr(dashboard, "unlockProtectiveStop", once_refused)
    robot.stop_on_moves = {1}
    assert arm.pre_push(Pose(0.5, 0.0, 0.01)).completed and robot.unlocks == 1

    def always_refused(self):
        raise RuntimeError("Unlock protective stop failure: Robot is in emergency stop")

    monkeypatch.setattr(dashboard, "unlockProtectiveStop", always_refused)
    robot.stop_on_moves = {robot.moves + 1}
    with pytest.raises(ProtectiveStop, match="refused to unlock the protective stop 3 times"):
        arm.push(Pose(0.55, 0.0, 0.01))


def test_the_release_after_an_unlock_is_waited_for(bare):
    """ "Protective stop releasing": the safety mode reads 3 for a while after the reply."""
    arm, robot = bare
    robot.release_s = 1.5
    robot.stop_on_moves = {1}
    assert arm.pre_push(Pose(0.5, 0.0, 0.01)).completed
    assert robot.unlocks == 1 and robot.moves == 3  # the stopped one, its retry, and down
    robot.release_s, robot.released_at = 60.0, None  # the next stop is slow to release
    robot.stop_on_moves = {robot.moves + 1}
    with pytest.raises(ProtectiveStop, match="still not released 10 s after"):
        arm.push(Pose(0.55, 0.0, 0.01))


def test_guarded_descents_run_at_the_contact_speed(bare):
    arm, robot = bare
    arm.pick(Pose(0.5, 0.0, 0.02))
    # above, down (guarded), up, home: only the descent is slow
    assert robot.speeds[1] == pytest.approx(arm.s.contact_speed_mps)
    assert robot.speeds[0] == robot.speeds[2] == pytest.approx(arm.s.speed_mps)


def test_a_dropped_rtde_link_is_reconnected_and_the_tool_set_again(bare):
    arm, robot = bare
    robot.link_drops = {2}  # as the descent goes out; the controller back after 3 s
    assert arm.pick(Pose(0.5, 0.0, 0.02)).completed
    assert arm.relinks == 1 and arm.receive.reconnects == 1
    assert robot.reuploads == 1  # the control reconnect's new script
    assert _tool_in_force(robot, arm) == []
    assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)  # home, as asked


def test_a_link_that_dropped_between_moves_gets_the_tool_before_the_next_move(bare):
    """ur_rtde's sendCommand reconnects a lost control link by itself, uploading a new
    script: no error is seen, and the next move would run with the installation's TCP."""
    arm, robot = bare
    arm.pre_push(Pose(0.5, 0.0, 0.01))
    robot.link_down_s = 0.0  # down and back between two primitives
    robot.drop_link()
    arm.control._connected = False
    assert arm.push(Pose(0.55, 0.0, 0.01)).completed
    assert arm.control.reconnects == 1 and robot.reuploads >= 1
    assert _tool_in_force(robot, arm) == []


def test_a_link_that_stays_down_is_one_line_for_the_operator(bare):
    arm, robot = bare
    robot.link_drops, robot.link_down_s = {1}, 1e6
    with pytest.raises(LinkLost, match="3 reconnects failed; check the robot's network cable"):
        arm.pre_push(Pose(0.5, 0.0, 0.01))
    robot.link_down_until = robot.clock()  # the cable back: the next primitive reconnects
    assert arm.pre_push(Pose(0.5, 0.0, 0.01)).completed and arm.relinks == 1


def test_a_ur_rtde_error_outside_a_move_is_one_line(bare, monkeypatch):
    arm, _ = bare

    def broken(self, pose):
        raise RuntimeError("getTCPOffset() function did not succeed!\nmore")

    monkeypatch.setattr(type(arm.control), "isPoseWithinSafetyLimits", broken)
    with pytest.raises(LinkLost, match=r"RTDE link failed \(getTCPOffset\(\) function did not"):
        arm.pick(Pose(0.5, 0.0, 0.02))


def test_a_stop_storm_faults_the_session(bare):
    arm, robot = bare
    robot.stop_on_moves = set(range(1, 1000))
    with pytest.raises(ProtectiveStop, match="11 protective stops in 600 s"):
        arm.place(Pose(0.5, 0.0, 0.05))
    assert robot.unlocks == 10


def test_an_abort_stops_the_motion(bare):
    arm, robot = bare
    arm.abort()
    with pytest.raises(MotionAborted):
        arm.pick(Pose(0.5, 0.0, 0.02))
    assert robot.moves == 0
    arm.home()  # homing clears the abort
    assert robot.moves == 1


def test_a_move_that_starts_late_is_waited_for_not_taken_as_ended(tmp_path, robotiq):
    """ur_rtde: an accepted async move may not have started when its progress is first read;
    the progress still reads the last move's end (-1 / -2 toggle) until it has."""
    robot = Robot(plant=None, start_delay_s=0.05)
    arm, _ = _arm(tmp_path, robot, robotiq)
    result = arm.pre_push(Pose(0.5, 0.05, 0.01))
    assert result.completed
    assert robot.tcp[:3] == pytest.approx([0.5, 0.05, 0.01])
    assert arm.push(Pose(0.45, 0.05, 0.01)).completed
    assert robot.tcp[:3] == pytest.approx([0.18, 0.0, 0.35], abs=2e-3)  # home


def test_the_force_sensor_is_zeroed_before_every_guarded_descent(tmp_path, robotiq):
    """A payload bias above the 15 N threshold would end every descent at once."""
    robot = Robot(plant=None, ft_bias_n=-22.0, obstacle_z_m=0.03)
    arm, rtde = _arm(tmp_path, robot, robotiq)
    result = arm.pick(Pose(0.5, 0.0, 0.01))  # a 3 cm object under a 1 cm target
    assert result.contact and robot.zeroings == 1
    calls = rtde.control.calls
    assert calls[calls.index("zeroFtSensor") + 1] == "moveL"  # right before the descent
    robot.obstacle_z_m = None
    free = arm.pre_push(Pose(0.5, 0.0, 0.01))
    assert not free.contact and robot.zeroings == 2
    assert robot.tcp[:3] == pytest.approx([0.5, 0.0, 0.01])  # it went all the way down


def test_a_guarded_descent_stops_at_contact_and_an_unguarded_move_trips_the_limit(
    tmp_path, robotiq
):
    """The controller protective-stops a move that pushes on into something (the fake: as
    the UR manual's force limit says); the arm's force guard is what keeps a descent that
    meets an object from doing so. An unguarded move into it stops, is unlocked and
    retried, and once the stops repeat the operator gets one line."""
    robot = Robot(plant=None, obstacle_z_m=0.03)
    arm, _ = _arm(tmp_path, robot, robotiq)
    assert arm.pick(Pose(0.5, 0.0, 0.01)).contact
    assert robot.collisions == [] and robot.unlocks == 0
    with pytest.raises(RobotError, match="protective stops in"):
        arm.move_to(Pose(0.5, 0.0, 0.01))  # commissioning's plain moveL, into the object
    assert robot.collisions and robot.unlocks >= 1
    assert all(speed > 0.05 for speed, _, _ in robot.collisions)  # transport speed, no guard


def test_home_lifts_straight_up_then_moves_the_joints_home(tmp_path, robotiq):
    robot = Robot(plant=None)
    arm, rtde = _arm(tmp_path, robot, robotiq)
    arm.pre_push(Pose(0.4, -0.1, 0.01, 0.5))
    rtde.control.calls.clear()
    result = arm.home()
    assert result.primitive.value == "home" and result.completed
    assert rtde.control.calls == ["moveL", "moveJ"]
    home = load_cell_file(write_cell(tmp_path)).arm.home_joints
    assert robot.q == pytest.approx(list(home))
    assert robot.tcp[:3] == pytest.approx(forward_kinematics(home)[:3])


def test_the_speed_scale_slows_every_move(tmp_path, robotiq):
    robot = Robot(plant=None)
    arm, _ = _arm(tmp_path, robot, robotiq, speed_scale=0.3)
    arm.pick(Pose(0.5, 0.0, 0.02))
    cell = load_cell_file(write_cell(tmp_path))
    allowed = [0.3 * v for v in (cell.arm.speed_mps, cell.arm.joint_speed_rps)]
    allowed.append(0.3 * cell.arm.contact_speed_mps)  # the guarded descent
    assert robot.speeds and all(min(abs(v - a) for a in allowed) < 1e-9 for v in robot.speeds)
    with pytest.raises(RobotError, match="speed scale must lie in"):
        _arm(tmp_path, robot, robotiq, speed_scale=1.5)


def test_the_real_ur_rtde_path_fails_fast_where_nothing_listens():
    from robot.ur5e.cell import connect_rtde

    t0 = time.monotonic()
    with pytest.raises(RobotError, match="no UR controller answered at 127.0.0.1"):
        connect_rtde("127.0.0.1")
    assert time.monotonic() - t0 < 10.0


# -- cameras -----------------------------------------------------------------------------------
def _box_cloud_mm(hand_eye, table_z_m=0.0):
    """A 4 cm cube on the table at (0.55, 0.05) and the table around it, seen by the camera."""
    xs, ys = np.meshgrid(np.linspace(0.31, 0.69, 240), np.linspace(-0.19, 0.19, 240))
    zs = table_z_m + np.where((abs(xs - 0.55) < 0.02) & (abs(ys - 0.05) < 0.02), 0.04, 0.0)
    base = np.stack([xs, ys, zs], -1).reshape(-1, 3)
    inv = np.linalg.inv(hand_eye)
    cam = (base @ inv[:3, :3].T + inv[:3, 3]) * 1000.0
    cam[::13] = np.nan
    return cam.reshape(240, 240, 3)


def test_zivid_clouds_go_through_the_hand_eye_and_the_one_projection(tmp_path, monkeypatch):
    cloud = _box_cloud_mm(HAND_EYE)
    monkeypatch.setitem(sys.modules, "zivid", fake_zivid_module(lambda: cloud))
    settings = load_cell_file(write_cell(tmp_path)).depth_camera
    camera = ZividCamera(settings, table_z_m=0.0)
    points = camera.capture_points()
    assert np.all(np.isfinite(points)) and len(points) < 240 * 240
    ws = Workspace()
    hm = ws.heightmap_from_points(points)
    r, c = ws.world_to_pixel(0.55, 0.05)
    assert hm[r, c] == pytest.approx(0.04, abs=1e-6)
    assert np.median(hm) == pytest.approx(0.0, abs=1e-6)
    assert (hm > 0.02).sum() == pytest.approx((0.04 / (ws.size_m / ws.pixels)) ** 2, rel=0.25)
    # a table 12 cm up in the base frame: the HAL's z is still the height above it
    raised = cloud_to_base(_box_cloud_mm(HAND_EYE, table_z_m=0.12), HAND_EYE, table_z_m=0.12)
    assert raised[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert raised[:, 2].max() == pytest.approx(0.04)


def test_zivid_captures_3d_reconnects_a_failed_capture_and_releases_on_close(tmp_path, monkeypatch):
    """A 3D-only settings file (capture_2d_3d would throw), two timeouts in a row recovered by
    reconnecting, three more said in one line; close disconnects and releases."""
    cloud = _box_cloud_mm(HAND_EYE)
    zivid = fake_zivid_module(lambda: cloud, failing_captures=2)
    monkeypatch.setitem(sys.modules, "zivid", zivid)
    camera = ZividCamera(load_cell_file(write_cell(tmp_path)).depth_camera, table_z_m=0.0)
    assert len(camera.capture_points()) > 0 and camera.reconnects == 2
    assert len(zivid.state["cameras"]) == 3  # connected again after each failure
    zivid.state["failing"] = 3
    with pytest.raises(CameraError, match="failed 3 times, the camera reconnected between them"):
        camera.capture_points()
    assert len(camera.capture_points()) > 0  # the next capture connects again
    camera.close()
    assert not zivid.state["cameras"][-1].connected and zivid.state["released"] == 1


def test_zivid_without_its_sdk_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "zivid", None)  # import zivid -> ImportError
    settings = load_cell_file(write_cell(tmp_path)).depth_camera
    with pytest.raises(CameraError, match="needs Zivid's native SDK"):
        ZividCamera(settings, 0.0)
    monkeypatch.setitem(sys.modules, "zivid", fake_zivid_module(lambda: None, fail_connect=True))
    with pytest.raises(CameraError, match="no Zivid camera 2340ABCD answered"):
        ZividCamera(settings, 0.0)


def test_side_camera_through_opencv_and_the_cell_colour(tmp_path):
    import cv2

    from app.domains.success import pick_succeeded
    from robot.types import Primitive, PrimitiveResult

    red = np.zeros((48, 64, 3), np.uint8)
    red[10:30, 10:40] = (20, 20, 200)  # BGR: a red target in the gripper
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"side_{i}.png"), red)
    settings = load_cell_file(
        write_cell(tmp_path, **{"side_camera.device": f'"{tmp_path}/side_%d.png"'})
    ).side_camera
    cam = OpenCVSideCamera(settings)
    image = cam.capture()
    assert image.shape == (48, 64, 3) and tuple(image[20, 20]) == (200, 20, 20)  # RGB

    class _Cell:
        side_camera = cam
        colour_thresholds = load_cell_file(write_cell(tmp_path)).colour

    held = PrimitiveResult(Primitive.PICK, completed=True, object_detected=True)
    assert pick_succeeded("target-colour", held, _Cell())
    _Cell.colour_thresholds = load_cell_file(write_cell(tmp_path, **{"colour.channel": 1})).colour
    assert not pick_succeeded("target-colour", held, _Cell())  # looking for green now
    with pytest.raises(CameraError, match="did not open"):
        OpenCVSideCamera(
            load_cell_file(
                write_cell(tmp_path, **{"side_camera.device": '"/nonexistent/cam%d.png"'})
            ).side_camera
        )


def test_the_console_shows_a_reduced_speed():
    from console.server import Console

    console = Console(lambda command: None, "block-push", 0.5, port=8797, speed_scale=0.3)
    try:
        assert "arm at **30% speed**" in console._status_text(None)
    finally:
        console.close()


def test_a_controller_that_refuses_control_leaves_nothing_connected(monkeypatch):
    """The receive interface connects, the control interface raises (ur_rtde's constructor
    throws when the script cannot start, e.g. in Local mode): the receive one is closed
    again and the line says remote control, not "no controller answered"."""
    import types

    opened = []

    class Receive:
        def __init__(self, ip):
            opened.append(self)
            self.closed = False

        def disconnect(self):
            self.closed = True

    def refused(ip):
        raise RuntimeError("Failed to start control script, is the robot in remote control?")

    modules = {
        "rtde_receive": types.SimpleNamespace(RTDEReceiveInterface=Receive),
        "rtde_control": types.SimpleNamespace(RTDEControlInterface=refused),
        "dashboard_client": types.SimpleNamespace(DashboardClient=None),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    from robot.ur5e.cell import connect_rtde

    with pytest.raises(RobotError, match="answers but refused the RTDE control interface"):
        connect_rtde("127.0.0.1")
    assert len(opened) == 1 and opened[0].closed
