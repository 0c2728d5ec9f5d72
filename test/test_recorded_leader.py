"""A leader from a recording (issue 13 item 7): sim_world.recorded_leader and formation-run
--leader-bag, on synthetic bags of each pose message type (written with rosbags: rosbag2
directories with MCAP or SQLite3 storage, a bare .mcap) and on the real rosbag2 bags of
/work/shared/realbags (they carry no poses)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from formation_ctrl.bag import typestore
from formation_ctrl.geometry import wrap
from sim_world.cli import run as run_cli
from sim_world.offline import run_offline
from sim_world.recorded_leader import (
    RecordedTrajectory,
    RecordingError,
    check_replayed,
    load_recording,
    recorded_trajectory,
    recording_overrides,
    scenario_leader,
)
from sim_world.scenario import ScenarioError, build_setup, load_scenario

REALBAGS = Path("/work/shared/realbags")
T0_NS = 1_700_000_000_123_456_789          # header stamp of the first pose (ns)
PERIOD_NS = 50_000_000                    # 20 Hz poses
TYPES = {"pose": "geometry_msgs/msg/PoseStamped",
         "cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
         "odom": "nav_msgs/msg/Odometry", "tf": "tf2_msgs/msg/TFMessage"}


def figure_eight(n: int = 400, a: float = 200.0, period: float = 60.0) -> np.ndarray:
    """``(n, 3)`` [x, y, yaw] of a lemniscate of Gerono every 50 ms (~21-30 m/s, radius >= a)."""
    t = np.arange(n) * PERIOD_NS * 1e-9
    w = 2 * math.pi / period
    return np.column_stack([a * np.sin(w * t) + 40.0, 0.5 * a * np.sin(2 * w * t) - 7.0,
                            np.arctan2(np.cos(2 * w * t), np.cos(w * t))])


def _header(ns: int, frame: str):
    T = typestore().types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def _pose(p):
    T = typestore().types
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=1.5),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(p[2] / 2),
                                                      w=math.cos(p[2] / 2)))


def _message(kind: str, ns: int, p, frame: str = "map"):
    T = typestore().types
    msgtype = TYPES[kind]
    if kind == "pose":
        return T[msgtype](header=_header(ns, frame), pose=_pose(p))
    cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(p),
                                                     covariance=np.zeros(36))
    if kind == "cov":
        return T[msgtype](header=_header(ns, frame), pose=cov)
    if kind == "odom":
        tw = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return T[msgtype](header=_header(ns, frame), child_frame_id="base_link", pose=cov,
                          twist=tw)

    def transform(child, q):
        return T["geometry_msgs/msg/TransformStamped"](
            header=_header(ns, frame), child_frame_id=child, transform=T[
                "geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](
                    x=float(q[0]), y=float(q[1]), z=0.0), rotation=_pose(q).orientation))
    # the leader and another robot in every message
    return T[msgtype](transforms=[transform("other/base_link", [p[0] + 5, p[1], 0.0]),
                                  transform("base_link", p)])


def write_bag(path: Path, kind: str, poses: np.ndarray, stamps: np.ndarray | None = None,
              topic: str = "/leader", storage: StoragePlugin = StoragePlugin.MCAP,
              bare: bool = False, extra_topic: bool = True, frames: list[str] | None = None
              ) -> Path:
    """A rosbag2 bag of ``poses`` on ``topic`` (header stamps ``stamps``, default 20 Hz from
    T0_NS; log times 1-40 ms later, jittered) plus a std_msgs/String topic; ``bare``: only
    the .mcap file; ``frames``: header frame of each message (default map). Returns the bag
    path."""
    store = typestore()
    stamps = T0_NS + PERIOD_NS * np.arange(len(poses)) if stamps is None else stamps
    delay = np.random.default_rng(3).integers(1_000_000, 40_000_000, len(poses))
    with Writer(path, version=9, storage_plugin=storage) as w:
        conn = w.add_connection(topic, TYPES[kind], typestore=store)
        chat = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store) \
            if extra_topic else None
        for i, (ns, p) in enumerate(zip(stamps, poses)):
            w.write(conn, int(T0_NS + PERIOD_NS * i + delay[i]),
                    store.serialize_cdr(_message(kind, int(ns), p, frames[i] if frames else
                                                 "map"), TYPES[kind]))
            if chat is not None and i % 10 == 0:
                w.write(chat, int(T0_NS + PERIOD_NS * i), store.serialize_cdr(
                    store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    if bare:
        mcap = path.parent / f"{path.name}.mcap"
        shutil.move(path / f"{path.name}.mcap", mcap)
        shutil.rmtree(path)
        return mcap
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """One figure-eight bag per message type: PoseStamped (MCAP directory),
    PoseWithCovarianceStamped (SQLite3 directory), Odometry (bare .mcap), TFMessage (/tf)."""
    root = tmp_path_factory.mktemp("leader_bags")
    p = figure_eight()
    return {"pose": write_bag(root / "pose", "pose", p),
            "cov": write_bag(root / "cov", "cov", p, storage=StoragePlugin.SQLITE3),
            "odom": write_bag(root / "odom", "odom", p, topic="/odom", bare=True),
            "tf": write_bag(root / "tf", "tf", p, topic="/tf")}


TOPIC = {"pose": "/leader", "cov": "/leader", "odom": "/odom", "tf": "/tf"}


@pytest.mark.parametrize("kind", list(TYPES))
def test_each_message_type_gives_the_header_stamped_poses(bags, kind) -> None:
    frame = "base_link" if kind == "tf" else None
    rec = load_recording(bags[kind], TOPIC[kind], frame)
    p = figure_eight()
    assert rec.msgtype == TYPES[kind] and rec.frame == "map" and rec.stamp0_ns == T0_NS
    # times from the header stamps, not the (jittered) log times
    np.testing.assert_array_equal(rec.t_ns, PERIOD_NS * np.arange(len(p)))
    assert rec.duration == pytest.approx(19.95, abs=1e-12)
    np.testing.assert_allclose(rec.pose[:, :2], p[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap(rec.pose[:, 2] - p[:, 2]), 0.0, atol=1e-12)
    assert np.all(np.abs(np.diff(rec.pose[:, 2])) < math.pi)        # unwrapped
    # the topic may be left out when the bag has one pose topic
    if kind != "tf":
        assert load_recording(bags[kind], None).topic == TOPIC[kind]


def test_interpolation_exact_at_the_samples_and_linear_between(bags) -> None:
    rec = load_recording(bags["pose"], "/leader")
    start = (0.0, 0.0, rec.pose[0, 2])                    # no rotation, only a translation
    tr = recorded_trajectory(rec, start, 0.01)
    assert isinstance(tr, RecordedTrajectory) and tr.dt == 0.01
    assert len(tr.t) == 1996 and tr.t[-1] == pytest.approx(19.95)
    moved = rec.pose - [*rec.pose[0, :2], 0.0]
    np.testing.assert_array_equal(tr.state[::5], moved)            # every 5th step is a pose
    for j in range(1, 5):                                          # and linear in between
        np.testing.assert_allclose(tr.state[j:-1:5], moved[:-1] + j / 5 * np.diff(moved, axis=0),
                                   rtol=0, atol=1e-12)
    # sample(t) = the grid; before t = 0: straight at u(0)
    np.testing.assert_array_equal(tr.sample(0.35)[0], tr.state[35])
    pre = tr.sample(-0.5)[0]
    np.testing.assert_allclose(pre[:2], tr.state[0, :2] - 0.5 * tr.initial_speed * np.array(
        [math.cos(tr.state[0, 2]), math.sin(tr.state[0, 2])]), atol=1e-12)
    # body velocity [u, v, r]: the local linear fit of the poses; the figure-eight's own
    # velocity, forward (its heading is the velocity's direction), and its yaw rate
    w, tt = 2 * math.pi / 60.0, tr.t
    speed = 200.0 * w * np.hypot(np.cos(w * tt), np.cos(2 * w * tt))
    # (a +-0.5 s window: shortened by (r h)^2 / 6 in turns; one-sided, so biased by the
    # acceleration, within 0.5 s of the ends)
    assert tr.initial_speed == pytest.approx(speed[0], rel=2e-3)
    inner = (tt > 0.5) & (tt < tt[-1] - 0.5)
    np.testing.assert_allclose(np.hypot(tr.nu[inner, 0], tr.nu[inner, 1]), speed[inner],
                               rtol=5e-3)
    np.testing.assert_allclose(np.hypot(tr.nu[:, 0], tr.nu[:, 1]), speed, rtol=3e-2)
    assert np.all(np.abs(tr.nu[:, 1]) < 0.01 * tr.nu[:, 0])
    yaw_rate = np.gradient(np.unwrap(np.arctan2(np.cos(2 * w * tt), np.cos(w * tt))), 0.01)
    np.testing.assert_allclose(tr.nu[inner, 2], yaw_rate[inner], rtol=1e-2, atol=2e-3)
    np.testing.assert_allclose(tr.nu[:, 2], yaw_rate, atol=2e-2)
    assert np.all(np.isnan(tr.delta))


def test_heading_interpolates_along_the_shortest_angle(tmp_path) -> None:
    poses = np.array([[0.0, 0.0, 3.1], [1.0, 0.0, -3.1], [2.0, 0.0, -3.0]])
    rec = load_recording(write_bag(tmp_path / "b", "pose", poses), "/leader")
    np.testing.assert_allclose(rec.pose[:, 2], [3.1, 2 * math.pi - 3.1, 2 * math.pi - 3.0])
    tr = recorded_trajectory(rec, (0.0, 0.0, 3.1), 0.01)
    mid = tr.state[2, 2]                                     # between 3.1 and -3.1: near pi
    assert mid == pytest.approx(3.1 + 0.4 * (2 * math.pi - 6.2), abs=1e-12)


def test_shift_puts_the_first_pose_at_the_scenario_start(bags) -> None:
    sc = load_scenario("v_shape")
    sc["leader"]["initial"] = {"x": 5.0, "y": -3.0, "psi": 0.7, "u": 25.0}
    setup = build_setup(sc, None, recording_overrides(sc, bags["odom"], "/odom"))
    tr = setup.leader_trajectory
    np.testing.assert_allclose(tr.state[0], [5.0, -3.0, 0.7], atol=1e-12)
    rec = tr.recording
    # a rigid motion: distances from the start and the turn of the heading are kept
    np.testing.assert_allclose(np.hypot(*(tr.state[::5, :2] - tr.state[0, :2]).T),
                               np.hypot(*(rec.pose[:, :2] - rec.pose[0, :2]).T), atol=1e-9)
    np.testing.assert_allclose(tr.state[::5, 2] - 0.7, rec.pose[:, 2] - rec.pose[0, 2],
                               atol=1e-12)
    # the world replays it; the followers start behind it in the leader's axes at t_start
    world = setup.make_world()
    assert world.poses()[0][:2] == pytest.approx(tr.sample(-0.5)[0][:2])


def test_run_lasts_the_recording_unless_t_end_is_shorter(bags) -> None:
    sc = load_scenario("v_shape")
    full = build_setup(sc, None, recording_overrides(sc, bags["pose"], "/leader"))
    assert full.n_steps == 2045                                   # (19.95 + 0.5) / 0.01
    assert full.scenario["t_end"] == pytest.approx(19.95)
    short = build_setup(sc, None, recording_overrides(sc, bags["pose"], "/leader", t_end=3.0))
    assert short.n_steps == 350
    longer = build_setup(sc, None, recording_overrides(sc, bags["pose"], "/leader", t_end=90.0))
    assert longer.n_steps == 2045                                 # clipped to the recording


def test_consensus_takes_a_recorded_leader(bags) -> None:
    sc = load_scenario("consensus_line")
    setup = build_setup(sc, None, recording_overrides(sc, bags["tf"], "/tf", "base_link",
                                                      t_end=2.0))
    check_replayed(setup)
    assert isinstance(setup.leader_trajectory, RecordedTrajectory)


def test_model_leader_unchanged_without_a_recording() -> None:
    sc = load_scenario("v_shape")
    traj, t_end = scenario_leader(sc["leader"], 0.01, -0.5, 25.0)
    assert t_end == 25.0 and not isinstance(traj, RecordedTrajectory)
    assert traj is build_setup("v_shape").leader_trajectory      # the same cache entry


def test_offline_v_shape_behind_a_recorded_figure_eight_converges(bags) -> None:
    sc = load_scenario("v_shape")
    setup = build_setup(sc, None, recording_overrides(sc, bags["cov"], "/leader"))
    out = run_offline(setup)
    lead = setup.leader_trajectory.state                      # replayed as sampled
    np.testing.assert_array_equal(out["planar"][50:, 0, :2], lead[:, :2])
    np.testing.assert_allclose(wrap(out["planar"][50:, 0, 2] - lead[:, 2]), 0.0, atol=1e-12)
    err = np.linalg.norm(out["status.formation_error"], axis=2)        # (K, 3) m
    t = out["t"]
    # measured: max over t >= 3 s 0.40 / 0.70 / 0.73 m (at the tips of the eight, radius
    # 200 m at 30 m/s), over the last 2 s 0.029 / 0.012 / 0.012 m
    assert err[t >= 3.0].max() < 1.0
    assert err[t >= t[-1] - 2.0].max() < 0.05
    assert not out["status.heading_flip"].any()


# ------------------------------------------------------------------------------------------
# errors: one RecordingError naming the bag and the topic

def _poses_with(n: int = 40) -> np.ndarray:
    return figure_eight(n)


def _case(tmp: Path, name: str):
    """(bag path, topic, frame, expected message fragment) of one error case."""
    p = _poses_with()
    st = T0_NS + PERIOD_NS * np.arange(len(p))
    if name == "missing topic":
        return write_bag(tmp / name, "pose", p), "/odom", None, \
            "no topic /odom; pose topics of this bag: /leader (geometry_msgs/msg/PoseStamped)"
    if name == "wrong type":
        return write_bag(tmp / name, "pose", p), "/chatter", None, \
            "is of type std_msgs/msg/String, not one of PoseStamped"
    if name == "one pose":
        return write_bag(tmp / name, "pose", p[:1]), "/leader", None, "1 pose(s)"
    if name == "gap":
        st = st.copy()
        st[20:] += 700_000_000
        return write_bag(tmp / name, "pose", p, st), "/leader", None, \
            "gap of 0.750 s without a pose after t = 0.950 s (the limit is 0.5 s)"
    if name == "non-monotonic":
        st = st.copy()
        st[[10, 11]] = st[[11, 10]]
        return write_bag(tmp / name, "odom", p, st, topic="/odom"), "/odom", None, \
            "header stamps not increasing: message 11"
    if name == "unset stamps":
        return write_bag(tmp / name, "pose", p, np.zeros(len(p), np.int64)), "/leader", None, \
            "the publisher did not set header.stamp"
    if name == "non-finite":
        q = p.copy()
        q[7, 1] = np.nan
        return write_bag(tmp / name, "cov", q), "/leader", None, \
            "1 pose(s) with non-finite values (first: message 7"
    if name == "tf several":
        return write_bag(tmp / name, "tf", p, topic="/tf"), "/tf", None, \
            "several transforms; choose the leader's frame among the child frames base_link, " \
            "other/base_link"
    if name == "tf frame":
        return write_bag(tmp / name, "tf", p, topic="/tf"), "/tf", "odom", "no transform to odom"
    if name == "two frames":
        return write_bag(tmp / name, "pose", p, frames=["map"] * 20 + ["odom"] * 20), \
            "/leader", None, "poses in several frames (map, odom)"
    if name == "truncated":
        bag = write_bag(tmp / name, "pose", p)
        mcap = bag / f"{name}.mcap"
        mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
        return bag, "/leader", None, "damaged bag: "
    if name == "not a bag":
        (tmp / "x.mcap").write_text("hello")
        return tmp / "x.mcap", "/leader", None, "not a readable rosbag2 bag"
    if name == "no such bag":
        return tmp / "nothing", "/leader", None, "no such file or directory"
    if name == "too short":
        st = T0_NS + np.array([0, 5_000_000])
        return write_bag(tmp / name, "pose", p[:2], st), "/leader", None, \
            "lasts 0.005 s, less than one world step (0.01 s)"
    raise KeyError(name)


ERRORS = ["missing topic", "wrong type", "one pose", "gap", "non-monotonic", "unset stamps",
          "non-finite", "tf several", "tf frame", "two frames", "truncated", "not a bag",
          "no such bag", "too short"]


@pytest.mark.parametrize("name", ERRORS)
def test_bad_recordings_give_one_clear_error(tmp_path, name) -> None:
    bag, topic, frame, expected = _case(tmp_path, name)
    sc = load_scenario("v_shape")
    with pytest.raises(RecordingError) as err:      # a gap is refused with strict only
        recording_overrides(sc, bag, topic, frame, strict=name == "gap")
        recorded_trajectory(load_recording(bag, topic, frame), (0, 0, 0), 0.01)
    text = str(err.value)
    assert text.startswith(f"leader bag {bag}") and expected in text, text
    if topic and name not in ("no such bag", "not a bag"):
        assert f", topic {topic}:" in text


def test_recording_field_errors_name_the_field(bags) -> None:
    sc = load_scenario("v_shape")
    sc["leader"]["recording"] = {"bag": str(bags["pose"]), "topik": "/leader"}
    with pytest.raises(ScenarioError, match="field 'leader.recording': unknown keys"):
        build_setup(sc)
    sc["leader"]["recording"] = {"bag": str(bags["pose"]), "topic": "/nope"}
    with pytest.raises(ScenarioError, match=r"field 'leader.recording': leader bag .*no topic "
                                            r"/nope"):
        build_setup(sc)


@pytest.mark.skipif(not REALBAGS.is_dir(), reason="no /work/shared/realbags")
@pytest.mark.parametrize("bag", sorted(p.name for p in REALBAGS.glob("*.mcap")))
def test_real_rosbag2_bags_have_no_pose_topic(bag) -> None:
    from formation_ctrl.bag import read_bag
    topics = read_bag(REALBAGS / bag, topics=[]).topics
    with pytest.raises(RecordingError) as err:
        load_recording(REALBAGS / bag, "/odom")
    text = str(err.value)
    assert "no pose topic in this bag" in text and str(REALBAGS / bag) in text
    for name, info in topics.items():                       # it lists what the bag contains
        assert name in text and info.msgtype.split("/")[-1] in text


def test_schemes_without_a_replayed_leader_are_refused(bags) -> None:
    args = run_cli.parse_args(["hexagon", "--leader-bag", str(bags["pose"]), "--no-record"])
    with pytest.raises(RecordingError, match="scheme virtual_leader.* has no leader vehicle"):
        run_cli.run(args)
    args = run_cli.parse_args(["v_shape_multibody", "--leader-bag", str(bags["pose"]),
                               "--no-record"])
    with pytest.raises(RecordingError, match="scheme multibody cannot replay a recorded leader"):
        run_cli.run(args)


def test_formation_run_bad_bag_exits_2_without_traceback(tmp_path) -> None:
    from dds_util import private_env
    bag = write_bag(tmp_path / "b", "pose", _poses_with())
    res = subprocess.run([str(Path(sys.executable).parent / "formation-run"), "v_shape",
                          "--leader-bag", str(bag), "--leader-topic", "/odom", "--no-record"],
                         capture_output=True, text=True, timeout=60, env=private_env())
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"formation-run: leader bag {bag}, topic /odom: no topic /odom" in res.stderr


def test_formation_run_over_dds_behind_a_recorded_odometry(bags, tmp_path) -> None:
    """Lockstep over DDS == offline (1e-9) with the leader replayed from a bare .mcap."""
    from formation_ctrl.bag import pose_from_msg

    from dds_util import formation_run, read_bag
    res = formation_run("v_shape", "--leader-bag", str(bags["odom"]), "--leader-topic", "/odom",
                        "--t-end", "1", "--bag-dir", str(tmp_path), "--name", "r", "--no-markers")
    assert res.returncode == 0, res.stdout + res.stderr
    sc = load_scenario("v_shape")
    setup = build_setup(sc, None, recording_overrides(sc, bags["odom"], "/odom", t_end=1.0))
    offline = run_offline(setup)
    topics = read_bag(tmp_path / "r", [f"/{v}/pose" for v in setup.world_vehicles])
    for i, vehicle in enumerate(setup.world_vehicles):
        recorded = topics[f"/{vehicle}/pose"]
        assert [stamp // 10_000_000 for stamp, _ in recorded] == list(range(setup.n_steps))
        dds = np.array([pose_from_msg(m) for _, m in recorded])
        assert np.max(np.abs(dds - offline["poses"][:setup.n_steps, i])) <= 1e-9, vehicle
    # the run's scenario (in the bag's logs) carries the recording
    logged = load_scenario(tmp_path / "r" / "logs" / "scenario.yaml")
    assert logged["leader"]["recording"]["topic"] == "/odom" and logged["t_end"] == 1.0
