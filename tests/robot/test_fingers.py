import math

import numpy as np
import pytest

from robot.fingers import FingerGeometry, draw_fingers
from robot.types import Pose


def test_fingers_drawn_at_pose_and_opening(workspace):
    hm = np.zeros((128, 128), np.float32)
    tcp = Pose(0.5, 0.0, 0.01, 0.0)  # yaw 0: fingers close along y
    out = draw_fingers(hm, workspace, tcp, opening_m=0.04)
    assert hm.max() == 0.0  # the input is not modified
    rows, cols = np.nonzero(out)
    xs, ys = workspace.pixel_to_world(rows, cols)
    assert np.all(np.abs(xs - 0.5) <= 0.011 + 1e-9)  # pad length 22 mm along x
    assert set(np.sign(ys).astype(int)) == {-1, 1}  # two pads, one each side
    assert np.all((np.abs(ys) >= 0.02 - 1e-9) & (np.abs(ys) <= 0.032 + 1e-9))
    assert out.max() == pytest.approx(0.07)  # TCP height + finger length


def test_fingers_turn_with_yaw_and_keep_existing_heights(workspace):
    hm = np.zeros((128, 128), np.float32)
    hm[64, 64] = 0.19
    out = draw_fingers(hm, workspace, Pose(0.5, 0.0, 0.01, math.pi / 2), opening_m=0.0)
    rows, cols = np.nonzero(out > 0.05)
    xs, ys = workspace.pixel_to_world(rows, cols)
    assert np.ptp(xs) > np.ptp(ys)  # at yaw 90 degrees the pads line up along x
    assert out[64, 64] == pytest.approx(0.19)


def test_fingers_capped_at_box_height(workspace):
    out = draw_fingers(
        np.zeros((128, 128), np.float32),
        workspace,
        Pose(0.5, 0.0, 0.18, 0.0),
        0.02,
        FingerGeometry(length_m=0.1),
    )
    assert out.max() == pytest.approx(workspace.height_m)
