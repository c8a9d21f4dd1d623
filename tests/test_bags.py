"""ROS 1 and ROS 2 bags, written with rosbags in the test and read back: poses, tf chains, time, gaps, damage.

The last test is the issue's check end to end: a bag of PoseStamped on
``/ee_pose`` at 100 Hz (a tilted 3-D loop traced four times, the tool tilting
with the phase) beside another pose topic, fitted from the command line.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from periodic_ds import PeriodicDS, datasets
from periodic_ds.cli import app
from periodic_ds.datasets import Demonstration, bag_topics, load_bag, write_bag
from periodic_ds.errors import DemonstrationError, RecordingWarning

rosbags = pytest.importorskip("rosbags", reason="the ROS bag tests need rosbags (the test extra installs it)")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

runner = CliRunner()
U = np.finfo(float).eps
NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # the first stamp: a time since the epoch, as a real recording's
KINDS = [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")]


def _store(ros):
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    if ros == 1:  # Noetic's store in rosbags has no tf2_msgs; a ROS 1 bag carries its definitions anyway
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return store


class Bag:
    """A bag written message by message with rosbags (``ros`` 1 or 2, ``storage`` "sqlite3" or "mcap")."""

    def __init__(self, path, ros=2, storage="sqlite3"):
        self.store, self.ros = _store(ros), ros
        self.writer = (Writer1(path) if ros == 1 else
                       Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                               else StoragePlugin.SQLITE3))
        self.serialize = self.store.serialize_ros1 if ros == 1 else self.store.serialize_cdr
        self.conns = {}

    def __enter__(self):
        self.writer.__enter__()
        return self

    def __exit__(self, *exc):
        return self.writer.__exit__(*exc)

    def header(self, ns, frame="base", seq=0):
        ty = self.store.types
        stamp = ty["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)
        return (ty["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame) if self.ros == 1 else
                ty["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))

    def pose(self, p, q):
        ty = self.store.types
        return ty["geometry_msgs/msg/Pose"](position=ty["geometry_msgs/msg/Point"](*map(float, p)),
                                            orientation=ty["geometry_msgs/msg/Quaternion"](*map(float, q)))

    def transform(self, ns, frame, child, p, q):
        ty = self.store.types
        tf = ty["geometry_msgs/msg/Transform"](translation=ty["geometry_msgs/msg/Vector3"](*map(float, p)),
                                               rotation=ty["geometry_msgs/msg/Quaternion"](*map(float, q)))
        return ty["geometry_msgs/msg/TransformStamped"](header=self.header(ns, frame), child_frame_id=child,
                                                        transform=tf)

    def write(self, topic, msgtype, ns, msg):
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.writer.write(self.conns[topic], int(ns), self.serialize(msg, msgtype))

    def pose_stamped(self, topic, stamps, positions, quats, receive=None, frame="base"):
        ty = self.store.types
        for k, (ns, p, q) in enumerate(zip(stamps, positions, quats)):
            msg = ty["geometry_msgs/msg/PoseStamped"](header=self.header(int(ns), frame, k), pose=self.pose(p, q))
            self.write(topic, "geometry_msgs/msg/PoseStamped", ns if receive is None else receive[k], msg)

    def string(self, topic, stamps):
        for ns in stamps:
            self.write(topic, "std_msgs/msg/String", ns, self.store.types["std_msgs/msg/String"](data="hello"))


def _loop(t, period=2.0):
    """A loop and a tool tilting about x with its phase: positions (n, 3), quaternions (n, 4), and the tilt angle."""
    w = 2 * np.pi / period
    pos = np.column_stack([0.45 + 0.1 * np.cos(w * t), 0.06 * np.sin(w * t), 0.3 + 0.01 * np.sin(2 * w * t)])
    angle = np.radians(12.0) * np.sin(w * t)
    quat = (Rotation.from_rotvec(angle[:, None] * [1.0, 0, 0]) * Rotation.from_quat([1.0, 0, 0, 0])).as_quat()
    return pos, quat, angle


def _path(tmp_path, ros, storage, name="rec"):
    return tmp_path / (f"{name}.bag" if ros == 1 else f"{name}_{storage}")


# ------------------------------------------------------------------ PoseStamped
@pytest.mark.parametrize("ros, storage", KINDS)
def test_posestamped_round_trip_is_exact_and_reports_its_timing(tmp_path, ros, storage):
    t = 0.01 * np.arange(400)
    pos, quat, _ = _loop(t)
    path = _path(tmp_path, ros, storage)
    with Bag(path, ros, storage) as bag:
        bag.pose_stamped("/ee_pose", T0 + np.round(t * NS).astype(np.int64), pos, quat)
        bag.string("/chatter", T0 + np.arange(0, 4 * NS, NS // 10))
    demo = load_bag(path)  # the one pose topic is found
    assert demo.dim == 3 and demo.n_points == 400 and demo.dt == 0.01
    # the grid is the stamps (whole nanoseconds): interpolation at a knot returns it, to rounding
    np.testing.assert_allclose(demo.positions, pos, rtol=0, atol=64 * U)
    np.testing.assert_allclose(demo.orientations, quat, rtol=0, atol=64 * U)
    m = demo.meta
    assert (m["topic"], m["msgtype"], m["time_source"], m["units"], m["frame"]) == (
        "/ee_pose", "geometry_msgs/msg/PoseStamped", "header", "m", "base")
    assert m["rate_hz"] == pytest.approx(100.0, rel=1e-9) and m["jitter_rms_s"] < 1e-9 and m["gaps_s"] == []
    topics = {b.topic: b for b in bag_topics(path)}
    assert (topics["/ee_pose"].count, topics["/ee_pose"].pose) == (400, True)
    assert topics["/chatter"].msgtype == "std_msgs/msg/String" and not topics["/chatter"].pose
    assert topics["/chatter"].rate_hz == pytest.approx(10.0) and topics["/ee_pose"].duration_s == pytest.approx(3.99)


def test_write_bag_and_load_agree_and_ros1_reads_as_ros2(tmp_path):
    demo = datasets.synthetic_wiping(n_laps=2, n_per_lap=100, period=2.0)
    a = load_bag(write_bag(tmp_path / "a", demo))
    b = datasets.load(write_bag(tmp_path / "b.bag", demo, ros=1))  # datasets.load reads a bag path too
    c = load_bag(write_bag(tmp_path / "c", demo, storage="mcap"), topic="/ee_pose")
    for d in (b, c):
        np.testing.assert_array_equal(d.positions, a.positions)
        np.testing.assert_array_equal(d.orientations, a.orientations)
    np.testing.assert_allclose(a.positions, demo.positions, rtol=0, atol=64 * U)
    with pytest.raises(DemonstrationError, match="exists already"):
        write_bag(tmp_path / "a", demo)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b.bag", "c"]  # no temporary left behind


def test_jittered_stamps_are_resampled_within_the_interpolation_bound(tmp_path, rng):
    dt, n = 0.01, 500
    jitter = rng.uniform(-0.002, 0.002, n)
    t = dt * np.arange(n) + jitter
    pos, quat, _ = _loop(t)
    path = tmp_path / "jitter"
    with Bag(path) as bag:
        bag.pose_stamped("/ee_pose", T0 + np.round(t * NS).astype(np.int64), pos, quat)
    demo = load_bag(path)
    assert demo.dt == 0.01  # the median step is within 1 % of 10 ms: the grid is snapped to 100 Hz
    steps = np.diff(np.round(t * NS) / NS)
    assert demo.meta["jitter_rms_s"] == pytest.approx(np.sqrt(np.mean((steps - dt) ** 2)), rel=1e-6)
    assert demo.meta["jitter_max_s"] == pytest.approx(np.abs(steps - dt).max(), rel=1e-6)
    grid = (np.round(t[0] * NS) / NS) + demo.times  # the resampled times, on the recording's clock
    truth, true_quat, angle = _loop(grid)
    # linear interpolation errs by at most h²/8 · max|x''| over a step h; here h ≤ dt + 4 ms, |x''| ≤ 0.1 w²
    h, w = dt + 0.004, 2 * np.pi / 2.0
    assert np.abs(demo.positions - truth).max() <= h**2 / 8 * 0.1 * w**2 * 1.01
    # the tool turns about one fixed axis, so slerp interpolates its angle linearly: the same bound, |φ''| ≤ A w²
    err = (Rotation.from_quat(demo.orientations).inv() * Rotation.from_quat(true_quat)).magnitude()
    assert err.max() <= h**2 / 8 * np.radians(12.0) * w**2 * 1.01


def test_unset_header_stamps_fall_back_to_receive_times_and_say_so(tmp_path):
    t = 0.01 * np.arange(300)
    pos, quat, _ = _loop(t)
    path = tmp_path / "nostamps.bag"
    with Bag(path, ros=1) as bag:
        bag.pose_stamped("/ee_pose", np.zeros(300, np.int64), pos, quat, receive=T0 + np.round(t * NS).astype(int))
    with pytest.warns(RecordingWarning, match="header stamps are zero.*receive times"):
        demo = load_bag(path)
    assert demo.meta["time_source"] == "receive" and demo.n_points == 300
    np.testing.assert_allclose(demo.positions, pos, rtol=0, atol=64 * U)


def test_a_gap_is_refused_with_its_time_or_split_at(tmp_path):
    t = 0.01 * np.arange(600)
    keep = (t < 2.0) | (t >= 2.5)
    pos, quat, _ = _loop(t)
    path = tmp_path / "gap"
    with Bag(path) as bag:
        bag.pose_stamped("/ee_pose", T0 + np.round(t[keep] * NS).astype(np.int64), pos[keep], quat[keep])
    with pytest.raises(DemonstrationError, match=r"no pose from t = 1\.990 s to 2\.500 s .*gaps='split'"):
        load_bag(path)
    first, second = load_bag(path, gaps="split")
    assert (first.n_points, second.n_points) == (200, 350)
    assert second.meta["t_start_s"] == pytest.approx(2.5) and first.meta["gaps_s"] == [[pytest.approx(1.99),
                                                                                       pytest.approx(2.5)]]
    np.testing.assert_allclose(second.positions, pos[250:], rtol=0, atol=64 * U)


# ------------------------------------------------------------------ tf, Odometry
@pytest.mark.parametrize("ros", [1, 2])
def test_a_tf_chain_is_composed_between_the_frames_asked_for(tmp_path, ros):
    """world -> base (static), base -> link and link -> tool (moving): the tool in world, against SciPy."""
    t = 0.01 * np.arange(300)
    tool, tool_q, _ = _loop(t)
    link = np.column_stack([0.1 * np.sin(t), np.zeros_like(t), 0.2 + 0.05 * t])
    link_q = Rotation.from_rotvec(0.3 * np.sin(t)[:, None] * [0.0, 0, 1]).as_quat()
    base, base_q = np.array([1.0, 2.0, 0.0]), Rotation.from_rotvec([0, 0, np.pi / 2]).as_quat()
    path = _path(tmp_path, ros, "sqlite3", "tf")
    with Bag(path, ros) as bag:
        ty = bag.store.types
        bag.write("/tf_static", "tf2_msgs/msg/TFMessage", T0, ty["tf2_msgs/msg/TFMessage"](
            transforms=[bag.transform(T0, "world", "base", base, base_q)]))
        for k, tk in enumerate(T0 + np.round(t * NS).astype(np.int64)):
            bag.write("/tf", "tf2_msgs/msg/TFMessage", tk, ty["tf2_msgs/msg/TFMessage"](transforms=[
                bag.transform(tk, "base", "link", link[k], link_q[k]),
                bag.transform(tk, "link", "tool", tool[k], tool_q[k])]))
    with pytest.raises(DemonstrationError, match="several transforms.*base -> link, link -> tool.*--child-frame"):
        load_bag(path, topic="/tf")
    demo = load_bag(path, topic="/tf", frame="world", child_frame="tool")
    r_wb, r_bl, r_lt = Rotation.from_quat(base_q), Rotation.from_quat(link_q), Rotation.from_quat(tool_q)
    expected = base + r_wb.apply(link + r_bl.apply(tool))
    np.testing.assert_allclose(demo.positions, expected, rtol=0, atol=1e-12)
    angle = (Rotation.from_quat(demo.orientations).inv() * (r_wb * r_bl * r_lt)).magnitude()
    assert angle.max() < 1e-7  # a few roundings of unit quaternions: the angle is ~sqrt(u)
    assert (demo.meta["frame"], demo.meta["child_frame"]) == ("world", "tool")
    inverse = load_bag(path, topic="/tf", frame="tool", child_frame="link")  # a hop walked backwards
    np.testing.assert_allclose(inverse.positions, -Rotation.from_quat(tool_q).inv().apply(tool), atol=1e-12)
    assert [t.frames for t in bag_topics(path) if t.topic == "/tf"] == [("base -> link", "link -> tool")]
    with pytest.raises(DemonstrationError, match="no frame 'hand'"):
        load_bag(path, topic="/tf", frame="world", child_frame="hand")


def test_odometry_and_transform_stamped_topics(tmp_path):
    t = 0.01 * np.arange(200)
    pos, quat, _ = _loop(t)
    path = tmp_path / "odom"
    with Bag(path) as bag:
        ty = bag.store.types
        cov = np.zeros(36)
        for k, tk in enumerate(T0 + np.round(t * NS).astype(np.int64)):
            odom = ty["nav_msgs/msg/Odometry"](
                header=bag.header(int(tk), "odom"), child_frame_id="base_link",
                pose=ty["geometry_msgs/msg/PoseWithCovariance"](pose=bag.pose(pos[k], quat[k]), covariance=cov),
                twist=ty["geometry_msgs/msg/TwistWithCovariance"](
                    twist=ty["geometry_msgs/msg/Twist"](linear=ty["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
                                                        angular=ty["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)),
                    covariance=cov))
            bag.write("/odom", "nav_msgs/msg/Odometry", tk, odom)
            bag.write("/ee", "geometry_msgs/msg/TransformStamped", tk,
                      bag.transform(int(tk), "base", "ee", pos[k] + 1.0, quat[k]))
    odom = load_bag(path, topic="/odom")
    np.testing.assert_allclose(odom.positions, pos, rtol=0, atol=64 * U)
    assert (odom.meta["frame"], odom.meta["child_frame"]) == ("odom", "base_link")
    ee = load_bag(path, topic="/ee", orientation=False)
    assert ee.orientations is None
    np.testing.assert_allclose(ee.positions, pos + 1.0, rtol=0, atol=64 * U)


# ------------------------------------------------------------------ bad bags
def test_topics_without_poses_missing_topics_and_several_candidates_are_named(tmp_path):
    t = 0.01 * np.arange(100)
    pos, quat, _ = _loop(t)
    stamps = T0 + np.round(t * NS).astype(np.int64)
    only_strings, two = tmp_path / "strings", tmp_path / "two"
    with Bag(only_strings) as bag:
        bag.string("/chatter", stamps)
    with pytest.raises(DemonstrationError, match=r"no topic holds poses.*/chatter \(std_msgs/msg/String, 100 m"):
        load_bag(only_strings)
    with pytest.raises(DemonstrationError, match=r"topic /chatter holds std_msgs/msg/String messages, which carry no "
                                                 "pose"):
        load_bag(only_strings, topic="/chatter")
    with Bag(two) as bag:
        bag.pose_stamped("/ee_pose", stamps, pos, quat)
        bag.pose_stamped("/goal", stamps, pos, quat)
    with pytest.raises(DemonstrationError, match=r"several topics hold poses: /ee_pose .*; /goal .*--topic"):
        load_bag(two)
    with pytest.raises(DemonstrationError, match=r"no topic '/ee'.*did you mean /ee_pose"):
        load_bag(two, topic="/ee")
    with pytest.raises(DemonstrationError, match="frame= and child_frame= choose transforms"):
        load_bag(two, topic="/goal", frame="base")


def test_unset_orientations_are_refused_unless_left_out(tmp_path):
    t = 0.01 * np.arange(100)
    pos, _, _ = _loop(t)
    path = tmp_path / "zeroq"
    with Bag(path) as bag:
        bag.pose_stamped("/ee_pose", T0 + np.round(t * NS).astype(np.int64), pos, np.zeros((100, 4)))
    with pytest.raises(DemonstrationError, match=r"100 of 100 orientations are zero quaternions.*--no-orientation"):
        load_bag(path)
    assert load_bag(path, orientation=False).orientations is None


@pytest.mark.parametrize("ros, storage", KINDS)
def test_a_truncated_bag_is_one_line_on_the_command_line_and_nothing_is_written(tmp_path, ros, storage):
    demo = datasets.synthetic_wiping(n_laps=2, n_per_lap=100, period=2.0)
    path = write_bag(_path(tmp_path, ros, storage), demo, ros=ros, storage=storage)
    data_file = path if ros == 1 else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    with pytest.raises(DemonstrationError, match="truncated or corrupt"):
        load_bag(path)
    model = tmp_path / "m.safetensors"
    res = runner.invoke(app, ["fit", str(path), "-o", str(model), "--n-init", "1", "--quiet"])
    assert res.exit_code == 2 and "truncated or corrupt" in res.output and "reindex" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    assert not model.exists()


def test_the_command_line_lists_a_bags_topics(tmp_path):
    demo = datasets.synthetic_wiping(n_laps=2, n_per_lap=100, period=2.0)
    path = write_bag(tmp_path / "b", {"/ee_pose": demo, "/goal": demo})
    res = runner.invoke(app, ["datasets", str(path)], terminal_width=200)
    assert res.exit_code == 0, res.output
    rows = {line.split()[0]: line.split() for line in res.output.splitlines()[2:]}
    assert rows["/ee_pose"][1:4] == ["geometry_msgs/msg/PoseStamped", "200", "50"] and rows["/goal"][-1] == "yes"
    res = runner.invoke(app, ["datasets", str(tmp_path / "none.bag")])
    assert res.exit_code == 2 and "no such bag" in res.output


# ------------------------------------------------------------------ the check, end to end
@pytest.fixture(scope="module")
def bag_fit(tmp_path_factory):
    """A ROS 2 and a ROS 1 bag of the tilted loop traced four times at 100 Hz, and the CLI's fit of the first."""
    tmp = tmp_path_factory.mktemp("e2e")
    demo = datasets.synthetic_wiping(n_laps=4, n_per_lap=300, period=3.0, plane_tilt_deg=25.0)
    beside = datasets.synthetic_wiping(n_laps=4, n_per_lap=300, period=3.0, center=(0.5, 0.2, 0.3), name="goal")
    bags = {ros: write_bag(tmp / ("rec.bag" if ros == 1 else "rec"), {"/ee_pose": demo, "/goal": beside}, ros=ros)
            for ros in (1, 2)}
    model = tmp / "model.safetensors"
    res = runner.invoke(app, ["fit", str(bags[2]), "--topic", "/ee_pose", "-o", str(model), "--n-init", "1",
                              "--epochs", "300", "--quiet"])
    assert res.exit_code == 0, res.output
    return bags, model, res.output, tmp


def test_a_bag_fitted_from_the_command_line_is_a_pose_skill_that_replays_the_recording(bag_fit):
    bags, model_path, output, _ = bag_fit
    assert "read 1200 poses of /ee_pose" in output and "100 Hz by header stamps" in output
    assert "learned the tool orientation" in output
    model = PeriodicDS.load(model_path)
    assert model.n_features_in_ == 3 and model.dt_ == 0.01 and model.system_.attitude is not None
    ros2 = load_bag(bags[2], topic="/ee_pose")
    ros1 = load_bag(bags[1], topic="/ee_pose")  # the ROS 1 bag reads to the same demonstration: one fit covers both
    np.testing.assert_array_equal(ros1.positions, ros2.positions)
    np.testing.assert_array_equal(ros1.orientations, ros2.orientations)
    from periodic_ds.evaluation import recording_check

    check = recording_check(model, [ros2])  # a rollout from the bag's first pose, settled over its last 1.5 laps
    assert check["loop_mean_rel"] <= 0.02 and check["loop_worst_rel"] <= 0.06
    assert check["orientation_error_deg_mean"] <= 3.0 and check["orientation_error_deg_max"] <= 3.0


def test_rollout_plot_and_simulate_handle_the_pose_skill(bag_fit):
    bags, model_path, _, tmp = bag_fit
    csv = tmp / "r.csv"
    res = runner.invoke(app, ["rollout", str(model_path), "--start", "0.5,0,0.45", "--t-max", "1", "-o", str(csv)])
    assert res.exit_code == 0, res.output
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert open(csv).readline().strip() == "start,t,x,y,z,qx,qy,qz,qw" and table.shape == (51, 9)
    np.testing.assert_allclose(np.linalg.norm(table[:, 5:], axis=1), 1.0, atol=8 * U)
    res = runner.invoke(app, ["plot", str(model_path), "-o", str(tmp / "figs"), "--t-max", "3", "--data",
                              str(bags[1]), "--topic", "/ee_pose"])
    assert res.exit_code == 0, res.output
    assert (tmp / "figs" / "orientation.png").read_bytes()[:4] == b"\x89PNG"
    metrics = json.loads((tmp / "figs" / "metrics.json").read_text())["orientation"]
    # from 30° off, e^{-k t} with k = 5 /s leaves 30° e^{-15} after 3 s: below the integrator's 1e-2° floor
    assert metrics["tilt_deg"] == 30.0 and metrics["to_target_deg_final_max"] < 1e-2
    pytest.importorskip("mujoco", reason="the simulated Panda needs the sim extra (MuJoCo)")
    res = runner.invoke(app, ["simulate", str(model_path), "--seconds", "3", "-o", str(tmp / "sim"), "--data",
                              str(bags[2]), "--topic", "/ee_pose"])
    assert res.exit_code == 0, res.output
    assert "follows the learned tool orientation" in res.output
    with np.load(tmp / "sim" / "trajectory.npz") as z:
        assert z["ee_quat"].shape == z["target_quat"].shape == (len(z["t"]), 4)
    summary = json.loads((tmp / "sim" / "summary.json").read_text())
    assert summary["orientation_to_demo_deg_mean"] is not None and (tmp / "sim" / "orientation.png").exists()


def test_fit_takes_the_bag_options_and_refuses_file_options_for_a_bag(bag_fit, tmp_path):
    bags = bag_fit[0]
    res = runner.invoke(app, ["fit", str(bags[2]), "-o", str(tmp_path / "m.safetensors"), "--columns", "0,1"])
    assert res.exit_code == 2 and "ROS bag" in res.output
    with pytest.raises(DemonstrationError, match="describe ROS bags"):
        datasets.load_spec("synthetic", topic="/ee_pose")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a bag's positions are in metres with their own step: no dt warning
        demos = datasets.load_spec(str(bags[2]), topic="/ee_pose", orientation=False)
    assert isinstance(demos[0], Demonstration) and demos[0].orientations is None
