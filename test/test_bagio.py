"""Bag I/O: typestore, conversions, fast CDR, the crash-safe recorder, offline bags."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from formation_ctrl import bagio

WRITER_SCRIPT = """
import sys, time
from formation_ctrl.bagio import BagRecorder, encode_clock, encode_pose_stamped
import numpy as np
with BagRecorder(sys.argv[1], {"/clock": "rosgraph_msgs/msg/Clock",
                               "/leader/pose": "geometry_msgs/msg/PoseStamped"}) as bag:
    k = 0
    while True:
        ns = time.time_ns()
        bag.write_raw("/clock", ns, encode_clock(ns))
        bag.write_raw("/leader/pose", ns, encode_pose_stamped(np.array([k, 0, 0, 0, 0, 0, 1.0]), ns))
        k += 1
        if k == 1:
            print("started", flush=True)
        time.sleep(0.002)
"""


def test_typestore_has_msg_defs_with_rosidl_hash():
    store = bagio.typestore()
    assert bagio.STATUS_TYPE in store.types and bagio.SPEC_TYPE in store.types
    generated = Path(sys.prefix) / "share" / "msg_defs" / "msg" / "FollowerStatus.json"
    if not generated.is_file():
        pytest.skip("msg_defs not built into this prefix")
    hashes = json.loads(generated.read_text())["type_hashes"]
    want = next(h["hash_string"] for h in hashes if h["type_name"] == bagio.STATUS_TYPE)
    assert store.hash_rihs01(bagio.STATUS_TYPE) == want


@pytest.mark.parametrize("frame", ["map", "", "m", "abcdefgh"])
def test_fast_encoders_equal_rosbags_serialization(frame):
    store = bagio.typestore()
    pose = np.array([1.5, -2.0, 0.25, 0.0, 0.0, 0.6, 0.8])
    twist = np.arange(6.0) - 2.5
    ns = 12_345_678_901
    ser = lambda m, t: bytes(store.serialize_cdr(m, t))  # noqa: E731
    assert bagio.encode_pose_stamped(pose, ns, frame) == ser(
        bagio.make_pose_stamped(pose, ns, frame), bagio.POSE_TYPE)
    assert bagio.encode_twist_stamped(twist, ns, frame) == ser(
        bagio.make_twist_stamped(twist, ns, frame), bagio.TWIST_TYPE)
    t = store.types
    for child in ("", "f1", "base_link"):
        odom = t[bagio.ODOM_TYPE](
            header=bagio._header(ns, frame), child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=bagio.make_pose_stamped(pose, 0).pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=bagio.make_twist_stamped(twist, 0).twist, covariance=np.zeros(36)))
        raw = bagio.encode_odometry(pose, twist, ns, frame, child)
        assert raw == ser(odom, bagio.ODOM_TYPE)
        st, vals = bagio.decode_stamped([raw], 6, child_frame=True, skip_doubles=43)
        assert st[0] == ns and np.array_equal(vals[0], twist)
    clock = t[bagio.CLOCK_TYPE](clock=bagio._time(ns))
    assert bagio.encode_clock(ns) == ser(clock, bagio.CLOCK_TYPE)
    assert bagio.encode_string("héllo") == ser(bagio.make_string("héllo"), bagio.STRING_TYPE)


def test_bulk_decode_mixed_frame_lengths():
    poses = np.random.default_rng(1).normal(size=(20, 7))
    raws = [bagio.encode_pose_stamped(p, 10 * i, "map" if i % 3 else "odom_long")
            for i, p in enumerate(poses)]
    stamps, vals = bagio.decode_stamped(raws, 7)
    assert np.array_equal(stamps, 10 * np.arange(20)) and np.array_equal(vals, poses)
    with pytest.raises(bagio.BagError):
        bagio.decode_stamped([raws[0][:30]], 7)


def test_conversions_round_trip_and_defaults():
    pose = np.array([1, 2, 3, 0, 0, np.sin(0.2), np.cos(0.2)])
    msg = bagio.make_pose_stamped(np.zeros(7), 0)
    assert np.array_equal(bagio.pose_from_msg(bagio.fill_pose(msg, pose)), pose)
    tw = bagio.make_twist_stamped(np.zeros(6), 0)
    assert np.array_equal(bagio.twist_from_msg(bagio.fill_twist(tw, np.arange(6.0))),
                          np.arange(6.0))
    fields = bagio.status_fields({"commanded": {"kind": "virtual_leader",
                                                "reference": ["vl1", "vl2"], "distance": 3}})
    assert fields["commanded"]["kind"] == 1 and fields["commanded"]["reference"] == "vl1,vl2"
    assert fields["speed_saturated"] is False and fields["formation_error"] == []
    with pytest.raises(bagio.BagError, match="unknown FollowerStatus"):
        bagio.status_fields({"no_such_field": 1})
    st = bagio.make_status({"vehicle": "f2", "formation_error": [0.1, -0.2],
                            "speed_saturated": True}, 5_000_000_001)
    raw = bagio.typestore().serialize_cdr(st, bagio.STATUS_TYPE)
    back = bagio.status_from_msg(bagio.typestore().deserialize_cdr(raw, bagio.STATUS_TYPE))
    assert back["stamp_ns"] == 5_000_000_001 and back["vehicle"] == "f2"
    assert back["formation_error"] == [0.1, -0.2] and back["speed_saturated"] is True
    # duck-typed (rclpy-like) object: float sequences become array('d')
    duck = SimpleNamespace(formation_error=None)
    bagio._set_float_seq(duck, "formation_error", [1.0, 2.0])
    assert list(duck.formation_error) == [1.0, 2.0] and not isinstance(duck.formation_error,
                                                                       np.ndarray)


def test_fill_status_on_generated_msg_defs_message():
    msg_mod = pytest.importorskip("msg_defs.msg")
    msg = msg_mod.FollowerStatus()
    bagio.fill_status(msg, {"vehicle": "f1", "commanded": {"distance": 10.0, "bearing": 0.3},
                            "leader_term_estimate": np.array([25.0, 0.1]),
                            "yaw_rate_saturated": True, "missed_inputs": 3})
    assert msg.commanded.distance == 10.0 and list(msg.leader_term_estimate) == [25.0, 0.1]
    assert msg.yaw_rate_saturated and msg.missed_inputs == 3


def test_recorder_writes_bag_readable_by_anyreader_and_mcap(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path = tmp_path / "bag"
    with bagio.BagRecorder(path, {"/leader/pose": bagio.POSE_TYPE}) as bag:
        bag.add_topic("/f1/status", bagio.STATUS_TYPE)
        bag.add_topic("/f1/status", bagio.STATUS_TYPE)           # same type: no-op
        with pytest.raises(bagio.BagError, match="already registered"):
            bag.add_topic("/f1/status", bagio.POSE_TYPE)
        for k in range(50):
            bag.write_raw("/leader/pose", k * 10, bagio.encode_pose_stamped(
                np.array([k, 0, 0, 0, 0, 0, 1.0]), k * 10))
            bag.write("/f1/status", k * 10, bagio.make_status({"vehicle": "f1"}, k * 10))
        bag.flush()
    bag.close()                                                   # idempotent
    with pytest.raises(bagio.BagError, match="closed"):
        bag.write_raw("/leader/pose", 0, b"")
    with AnyReader([path], default_typestore=bagio.typestore()) as reader:
        msgs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert len(msgs) == 100
    assert msgs[-1][1].vehicle == "f1" or msgs[-2][1].vehicle == "f1"
    with open(bag.mcap_path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    xs = [m.pose.position.x for _, ch, _, m in decoded if ch.topic == "/leader/pose"]
    assert xs == list(map(float, range(50)))
    with pytest.raises(bagio.BagError, match="exists"):
        bagio.BagRecorder(path, {})


def test_sigkill_leaves_bag_readable_up_to_one_second_before(tmp_path):
    """Issue 7: a SIGKILLed writer loses at most flush_period_s (1 s) of data."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    path = tmp_path / "crash"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(path)],
                            stdout=subprocess.PIPE, cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout.readline().strip() == b"started"
        time.sleep(2.6)
        killed = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
    data = bagio.read_bag(path)
    assert any("metadata.yaml" in p for p in data.problems)
    poses = data.topics["/leader/pose"]
    assert poses.count > 200
    assert (killed - max(poses.log_ns)) * 1e-9 < 1.0 + 0.25
    stamps, vals = bagio.decode_stamped(poses.data, 7)
    assert np.array_equal(vals[:, 0], np.arange(len(vals)))       # complete, in order
    n = 0
    mcap_file = next(path.glob("*.mcap"))
    with open(mcap_file, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                n += type(rec).__name__ == "Message"
        except (McapError, EOFError):
            pass                                                   # no footer: expected
    assert n == data.n_messages


def test_write_offline_bag_layout(tmp_path):
    setup, result = bagio.synthetic_run(duration=0.5, dt=0.05, n_followers=2)
    path = bagio.write_offline_bag(setup, result, tmp_path / "syn")
    data = bagio.read_bag(path)
    k = setup.n_steps + 1
    counts = {t: i.count for t, i in data.topics.items()}
    assert counts["/clock"] == k and counts["/f2/status"] == k and counts["/leader/odom"] == k
    assert counts["/formation/run_info"] == 1 and counts["/formation/summary"] == 1
    stamps, vals = bagio.decode_stamped(data.topics["/f1/pose"].data, 7)
    assert np.array_equal(stamps, np.arange(k) * 50_000_000)
    assert np.allclose(vals, result["poses"][:, 1])
    assert data.topics["/f1/pose"].log_ns == list(stamps)
    import yaml
    from formation_ctrl.evaluation import decode_string
    info = yaml.safe_load(decode_string(data.topics["/formation/run_info"].data[0]))
    assert info["mode"] == "offline" and info["follower_names"] == ["f1", "f2"]
    assert info["followers"]["f2"]["spec.distance"] == pytest.approx(15.7479, abs=1e-4)
