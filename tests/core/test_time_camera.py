from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.errors import ContractError
from fleetmine.core.geometry import Transform, matrix_to_quaternion, quaternion_to_matrix
from fleetmine.core.time import TimeWindow, format_iso_ns, from_sec_nsec, parse_iso_ns, to_sec_nsec


def test_parse_iso_keeps_all_nine_digits() -> None:
    ns = parse_iso_ns("2011-09-26 13:02:25.964389445")
    assert ns == 1317042145 * 10**9 + 964389445
    assert format_iso_ns(ns) == "2011-09-26 13:02:25.964389445"
    assert parse_iso_ns("2011-09-26 13:02:25") == 1317042145 * 10**9
    assert parse_iso_ns("2011-09-26 13:02:25.5") == 1317042145 * 10**9 + 500_000_000


@pytest.mark.parametrize("bad", ["", "2011-09-26", "2011-13-26 13:02:25.1", "2011-09-26 25:02:25.1", "x" * 30])
def test_parse_iso_rejects(bad: str) -> None:
    with pytest.raises(ValueError):
        parse_iso_ns(bad)


def test_sec_nsec_round_trip() -> None:
    assert to_sec_nsec(from_sec_nsec(12, 999_999_999)) == (12, 999_999_999)


def test_window_is_half_open() -> None:
    w = TimeWindow(start_ns=10, stop_ns=20)
    assert 10 in w and 19 in w and 20 not in w and 9 not in w
    assert 5 in TimeWindow()
    with pytest.raises(ValueError):
        TimeWindow(start_ns=3, stop_ns=2)


def _kitti_rig() -> StereoRig:
    left = CameraCalibration.pinhole(frame_id="cam_left", width=1242, height=375, fx=721.5377, cx=609.5593, cy=172.854)
    right = CameraCalibration.pinhole(frame_id="cam_right", width=1242, height=375, fx=721.5377, cx=609.5593,
                                      cy=172.854, tx=-721.5377 * 0.54)
    return StereoRig(left=left, right=right)


def test_stereo_baseline_from_projection() -> None:
    rig = _kitti_rig()
    assert rig.baseline == pytest.approx(0.54)
    assert rig.focal_baseline == pytest.approx(721.5377 * 0.54)


def test_calibration_foxglove_round_trip() -> None:
    rig = _kitti_rig()
    msg = rig.right.to_foxglove(123)
    back = CameraCalibration.from_foxglove(msg)
    assert msg.timestamp.ToNanoseconds() == 123
    assert (back.width, back.height, back.frame_id) == (1242, 375, "cam_right")
    np.testing.assert_array_equal(back.P, rig.right.P)
    np.testing.assert_array_equal(back.K, rig.right.K)


def test_bad_calibration_is_a_contract_error() -> None:
    with pytest.raises(ContractError, match="K needs 9"):
        CameraCalibration(frame_id="c", width=10, height=10, K=[1, 2], P=np.zeros((3, 4)))
    left = CameraCalibration.pinhole(frame_id="l", width=10, height=10, fx=5, cx=5, cy=5)
    with pytest.raises(ContractError, match="baseline"):
        StereoRig(left=left, right=left)


def test_projection_of_a_point() -> None:
    cam = CameraCalibration.pinhole(frame_id="c", width=100, height=100, fx=100, cx=50, cy=40)
    np.testing.assert_allclose(cam.project([[1.0, 2.0, 10.0]]), [[60.0, 60.0]])


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = -q if q[3] < 0 else q
        np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-9)
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix([0, 0.6, 0, 0.8])
    m[:3, 3] = [1, 2, 3]
    t = Transform.from_matrix(parent="world", child="cam", timestamp_ns=7, matrix=m)
    back = Transform.from_foxglove(t.to_foxglove())
    np.testing.assert_allclose(back.matrix(), m, atol=1e-9)
    assert (back.parent, back.child, back.timestamp_ns) == ("world", "cam", 7)


def test_box_iou_matrix_exact_values() -> None:
    from fleetmine.core.geometry import box_iou_matrix

    a = [[0, 0, 10, 10], [0, 0, 0, 0]]
    b = [[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]]
    np.testing.assert_allclose(box_iou_matrix(a, b), [[50 / 150, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert box_iou_matrix(np.zeros((0, 4)), b).shape == (0, 3)


def test_box_ioa_matrix_is_the_share_of_the_first_box_inside_the_second() -> None:
    from fleetmine.core.geometry import box_ioa_matrix

    a = [[0, 0, 10, 10], [0, 0, 0, 0]]
    b = [[5, 0, 15, 10], [-5, -5, 20, 20], [20, 20, 30, 30]]
    np.testing.assert_allclose(box_ioa_matrix(a, b), [[0.5, 1.0, 0.0], [0.0, 0.0, 0.0]])  # not symmetric: a's area
    np.testing.assert_allclose(box_ioa_matrix(b[1:2], a[:1]), [[100 / 625]])  # the big box is 16 % inside the small one
    assert box_ioa_matrix(a, np.zeros((0, 4))).shape == (2, 0)
