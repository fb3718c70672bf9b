"""The ROS 2 chair path with real CDR bytes, serialised by rosbags, over a loopback Zenoh session.

A "bridge" session plays zenoh-bridge-ros2dds: it puts sensor_msgs/LaserScan, nav_msgs/Odometry
and sensor_msgs/Imu CDR on the bridge's keys (namespace prefix, no leading slash) and reads the
geometry_msgs/Twist the chair publishes on cmd_vel.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from tandem.chair_runtime.ros2 import (
    Ros2ChairIO,
    Ros2Topics,
    bridge_key,
    command_to_twist,
    imu_from_cdr,
    laser_scan_from_cdr,
    odometry_from_cdr,
    yaw_from_quaternion,
)
from tandem.chair_runtime.transport import free_tcp_port
from tandem.common.errors import InputError
from tests.helpers import until as _until

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
NS = "chair1"
MOUNTS = {"laser_front": (0.5, 0.0, 0.0), "laser_back": (-0.5, 0.0, math.pi)}


def _header(t: float, frame: str):
    sec = math.floor(t)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9)),
                                    frame_id=frame)


def scan_cdr(frame: str, t: float, ranges: np.ndarray, angle_min: float = -math.pi / 2,
             increment: float = math.pi / 180) -> bytes:
    msg = T["sensor_msgs/msg/LaserScan"](
        header=_header(t, frame), angle_min=angle_min, angle_max=angle_min + (len(ranges) - 1) * increment,
        angle_increment=increment, time_increment=0.0, scan_time=0.1, range_min=0.05, range_max=8.0,
        ranges=np.asarray(ranges, np.float32), intensities=np.zeros(0, np.float32))
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))


def odom_cdr(t: float, x: float, y: float, yaw: float, v: float = 0.0, w: float = 0.0) -> bytes:
    g = "geometry_msgs/msg/"
    pose = T[g + "Pose"](position=T[g + "Point"](x=x, y=y, z=0.0),
                         orientation=T[g + "Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    twist = T[g + "Twist"](linear=T[g + "Vector3"](x=v, y=0.0, z=0.0), angular=T[g + "Vector3"](x=0.0, y=0.0, z=w))
    msg = T["nav_msgs/msg/Odometry"](
        header=_header(t, "odom"), child_frame_id="base_link",
        pose=T[g + "PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T[g + "TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def imu_cdr(t: float, yaw_rate: float, yaw: float | None) -> bytes:
    g = "geometry_msgs/msg/"
    cov = np.zeros(9)
    if yaw is None:
        cov[0] = -1.0
        yaw = 0.0
    msg = T["sensor_msgs/msg/Imu"](
        header=_header(t, "imu_link"),
        orientation=T[g + "Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        orientation_covariance=cov, angular_velocity=T[g + "Vector3"](x=0.0, y=0.0, z=yaw_rate),
        angular_velocity_covariance=np.zeros(9), linear_acceleration=T[g + "Vector3"](x=0.0, y=0.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9))
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Imu"))


def beam_at(ranges_deg: dict[int, float], n: int = 181) -> np.ndarray:
    """181 beams over −90…+90° (1° apart), +inf except the beams given as {degrees: range}."""
    r = np.full(n, np.inf)
    for deg, value in ranges_deg.items():
        r[deg + 90] = value
    return r


# --- pure codecs ---------------------------------------------------------------------------------


def test_bridge_keys_drop_the_leading_slash_and_prefix_the_namespace():
    assert bridge_key("/scan") == "scan"
    assert bridge_key("/scan", "/chair1") == "chair1/scan"
    assert bridge_key("front/scan", "chair1/") == "chair1/front/scan"
    with pytest.raises(InputError, match="valid ROS name"):
        bridge_key("scan*")


def test_laser_scan_cdr_keeps_geometry_stamp_frame_and_rep117_values():
    scan = laser_scan_from_cdr(scan_cdr("laser_front", 12.25, beam_at({0: 1.5, 10: -np.inf})))
    assert scan.frame == "laser_front" and scan.stamp == pytest.approx(12.25)
    assert scan.n_beams == 181 and scan.angle_min == pytest.approx(-math.pi / 2)
    assert scan.angle_increment == pytest.approx(math.pi / 180)
    assert scan.ranges[90] == pytest.approx(1.5) and np.isneginf(scan.ranges[100]) and np.isposinf(scan.ranges[0])


def test_odometry_and_imu_cdr_give_planar_pose_twist_and_yaw_rate():
    odom = odometry_from_cdr(odom_cdr(3.5, 1.0, -2.0, 0.6, v=0.4, w=-0.3))
    np.testing.assert_allclose(odom.pose, [1.0, -2.0, 0.6], atol=1e-12)
    np.testing.assert_allclose(odom.velocity, [0.4, -0.3])
    assert (odom.t, odom.frame, odom.child_frame) == (3.5, "odom", "base_link")
    imu = imu_from_cdr(imu_cdr(1.0, 0.25, yaw=-2.5))
    assert imu.yaw_rate == pytest.approx(0.25) and imu.yaw == pytest.approx(-2.5)
    assert imu_from_cdr(imu_cdr(1.0, 0.25, yaw=None)).yaw is None  # REP-145: no orientation


def test_yaw_from_quaternion_matches_a_rotation_about_z_and_ignores_a_half_turn_sign():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        assert yaw_from_quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)
        assert yaw_from_quaternion(0.0, 0.0, -math.sin(yaw / 2), -math.cos(yaw / 2)) == pytest.approx(yaw)  # q ≡ −q


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.5, 0.5), (0.0, 0.0, 2.0, -1.0), (0.1, -0.2, 0.3, 0.9), (0.3, 0.4, -1.2, 0.2)])
def test_yaw_of_a_quaternion_that_is_not_unit_length_is_scipys(q: tuple[float, float, float, float]) -> None:
    from scipy.spatial.transform import Rotation

    assert yaw_from_quaternion(*q) == pytest.approx(Rotation.from_quat(q).as_euler("ZYX")[0], abs=1e-12)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, math.nan, 1.0), (0.0, 0.0, math.inf, 1.0)])
def test_a_quaternion_without_a_rotation_is_refused(q: tuple[float, float, float, float]) -> None:
    with pytest.raises(InputError, match="quaternion"):
        yaw_from_quaternion(*q)


def test_garbled_cdr_is_an_input_error():
    with pytest.raises(InputError, match="not a CDR sensor_msgs/msg/LaserScan"):
        laser_scan_from_cdr(b"\x00\x01\x00\x00garbage")


def test_command_scaling_and_deadband():
    assert command_to_twist([1.0, 0.4], v_max=1.2, w_max=0.8) == pytest.approx((1.2, 0.32))
    assert command_to_twist([0.5, -0.2], v_max=1.2, w_max=0.8) == pytest.approx((0.6, 0.0))  # |ω| < 0.3
    assert command_to_twist([0.25, 0.25], v_max=1.2, w_max=0.8, deadband_mode="norm") == pytest.approx((0.3, 0.2))
    assert command_to_twist([-0.29, 0.0], v_max=1.2, w_max=0.8) == (0.0, 0.0)


def test_topics_file_reads_names_frames_limits_and_rejects_unknown_keys(tmp_path):
    f = tmp_path / "chair.yaml"
    f.write_text("scans: [front/scan, rear/scan]\nodom: wheel/odom\nimu: null\nv_max: 0.8\n"
                 "mounts: {laser_front: [0.5, 0, 0]}\n")
    topics = Ros2Topics.from_file(f, namespace="/ward3")
    assert topics.key(topics.scans[1]) == "ward3/rear/scan" and topics.imu is None and topics.v_max == 0.8
    f.write_text("scan: front\n")
    with pytest.raises(InputError, match=r"chair.yaml: unknown key\(s\) scan"):
        Ros2Topics.from_file(f)


# --- over Zenoh -----------------------------------------------------------------------------------


def _session(**endpoints: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    for name, eps in endpoints.items():
        conf.insert_json5(f"{name}/endpoints", json.dumps(eps))
    return zenoh.open(conf)


@pytest.fixture
def bridge_and_chair() -> Iterator[tuple[zenoh.Session, Ros2ChairIO, list]]:
    port = free_tcp_port()
    bridge = _session(listen=[f"tcp/127.0.0.1:{port}"])
    chair = _session(connect=[f"tcp/127.0.0.1:{port}"])
    twists: list = []
    sub = bridge.declare_subscriber(
        f"{NS}/cmd_vel", lambda s: twists.append(TS.deserialize_cdr(s.payload.to_bytes(), "geometry_msgs/msg/Twist")))
    topics = Ros2Topics(namespace=f"/{NS}", scans=("scan_front", "scan_back"), mounts=MOUNTS, v_max=1.2, w_max=0.8)
    io = Ros2ChairIO(chair, topics)
    try:
        yield bridge, io, twists
    finally:
        io.close()
        sub.undeclare()
        chair.close()
        bridge.close()


def test_two_lasers_merge_in_base_link_with_motion_compensation(bridge_and_chair):
    bridge, io, _ = bridge_and_chair
    # The chair drives forward at 1 m/s: x = 0 at t = 10.0, x = 0.2 at t = 10.2 (odom, yaw 0).
    odom = [odom_cdr(10.0 + 0.05 * k, 0.05 * k, 0.0, 0.0, v=1.0) for k in range(5)]
    front = scan_cdr("laser_front", 10.0, beam_at({0: 1.0}))  # wall 1 m ahead of a laser 0.5 m forward
    back = scan_cdr("laser_back", 10.2, beam_at({0: 1.0}))  # 1 m behind a rear laser facing back
    bad = b"\x00\x01\x00\x00not a scan"
    # until the routes exist, repeat the first sample (a repeated stamp replaces, never duplicates)
    assert _until(lambda: io.received["odom"] > 0, send=lambda: bridge.put(f"{NS}/odom", odom[0]))
    for payload in odom[1:]:
        bridge.put(f"{NS}/odom", payload)
    for k, payload in (("scan_front", front), ("scan_back", back), ("scan_front", bad),
                       ("imu", imu_cdr(10.2, 0.1, yaw=0.0))):
        bridge.put(f"{NS}/{k}", payload)
    assert _until(lambda: abs(io.odometry().t - 10.2) < 1e-6 and io.received["scan_back"] and io.received["imu"]
                  and io.rejected["scan_front"])
    merged = io.combined_scan()
    assert merged.frame == "base_link" and merged.stamp == pytest.approx(10.2) and merged.n_beams == 720
    finite = np.flatnonzero(np.isfinite(merged.ranges))
    assert len(finite) == 2
    ahead = int(np.argmin(np.abs(merged.angles)))  # bearing 0
    behind = int(np.argmin(np.abs(np.abs(merged.angles) - math.pi)))  # bearing ±π
    # front: seen at t = 10.0 1.5 m ahead of base_link; the chair has since moved 0.2 m toward it
    assert merged.ranges[ahead] == pytest.approx(1.3, abs=1e-6)
    assert merged.ranges[behind] == pytest.approx(1.5, abs=1e-6)  # taken at the target time
    np.testing.assert_allclose(io.odometry().pose, [0.2, 0.0, 0.0], atol=1e-12)
    assert io.imu().yaw_rate == pytest.approx(0.1)
    assert io.received["scan_front"] == 1 and "CDR" in io.last_rejection["scan_front"]


def test_commands_become_twists_on_cmd_vel_with_scaling_and_deadband(bridge_and_chair):
    _, io, twists = bridge_and_chair
    assert _until(lambda: bool(twists), send=lambda: io.send_command([1.0, -0.5]))
    t = twists[-1]
    assert (t.linear.x, t.angular.z) == pytest.approx((1.2, -0.4))
    assert (t.linear.y, t.linear.z, t.angular.x, t.angular.y) == (0.0, 0.0, 0.0, 0.0)
    # Twists of the first command may still be on their way: wait for the newest to be the second's.
    second = lambda: (twists[-1].linear.x, twists[-1].angular.z) == pytest.approx((0.0, 0.48))  # noqa: E731
    assert _until(second, send=lambda: io.send_command([0.2, 0.6]))  # v in the deadband
    io.close()  # closing stops the chair: its last Twist is zero (one publisher keeps the order)
    assert _until(lambda: (twists[-1].linear.x, twists[-1].angular.z) == (0.0, 0.0))


def test_a_scan_from_an_unknown_frame_is_refused_not_merged(bridge_and_chair):
    bridge, io, _ = bridge_and_chair
    unknown = scan_cdr("laser_top", 1.0, beam_at({0: 1.0}))
    assert _until(lambda: io.rejected["scan_front"] > 0, send=lambda: bridge.put(f"{NS}/scan_front", unknown))
    assert io.combined_scan() is None and "no mount" in io.last_rejection["scan_front"]


def test_stale_reason_names_silent_odometry_and_lasers_on_the_local_clock(bridge_and_chair):
    bridge, io, _ = bridge_and_chair
    now = [100.0]
    watched = Ros2ChairIO(io.session, io.topics, clock=lambda: now[0])  # arrivals aged on a clock we move
    try:
        assert watched.stale_reason() == ("ros2 odom never received; ros2 scan_front never received; "
                                          "ros2 scan_back never received")
        first = {"odom": odom_cdr(1.0, 0.0, 0.0, 0.0), "scan_front": scan_cdr("laser_front", 1.0, beam_at({})),
                 "scan_back": scan_cdr("laser_back", 1.0, beam_at({}))}
        for topic, payload in first.items():
            assert _until(lambda: watched.received[topic] > 0, send=lambda: bridge.put(f"{NS}/{topic}", payload))
        assert watched.stale_reason() == ""  # no IMU: it is not required
        now[0] += 0.5
        assert watched.stale_reason() == ""  # stale only beyond stale_after_s
        now[0] += 0.1
        assert watched.stale_reason() == ("ros2 odom stale (600 ms > 500 ms); ros2 scan_front stale (600 ms > 500 ms); "
                                          "ros2 scan_back stale (600 ms > 500 ms)")
        assert _until(lambda: watched.rejected["odom"] > 0, send=lambda: bridge.put(f"{NS}/odom", b"garbled"))
        assert "ros2 odom stale" in watched.stale_reason()  # a refused message is not a sign of life
        assert watched.counters()["ros2_rejected_odom"] == watched.rejected["odom"]
    finally:
        watched.close()
