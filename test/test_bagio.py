"""formation_ctrl.bag: typestore and field lists, conversions, fast CDR, the crash-safe recorder,
offline bags and the one reader."""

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

from formation_ctrl import bag as bagmod
from formation_ctrl.bag.messages import _header, _set_float_seq, _time
from formation_ctrl.stamps import stamp_of, step_stamp_ns

from support.scripted import chunk_offsets
from support.synthetic import synthetic_run

WRITER_SCRIPT = """
import sys, time
from formation_ctrl.bag import BagRecorder, encode_clock, encode_pose_stamped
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
    store = bagmod.typestore()
    assert bagmod.STATUS_TYPE in store.types and bagmod.SPEC_TYPE in store.types
    generated = Path(sys.prefix) / "share" / "msg_defs" / "msg" / "FollowerStatus.json"
    if not generated.is_file():
        pytest.skip("msg_defs not built into this prefix")
    hashes = json.loads(generated.read_text())["type_hashes"]
    want = next(h["hash_string"] for h in hashes if h["type_name"] == bagmod.STATUS_TYPE)
    assert store.hash_rihs01(bagmod.STATUS_TYPE) == want


@pytest.mark.parametrize("frame", ["map", "", "m", "abcdefgh"])
def test_fast_encoders_equal_rosbags_serialization(frame):
    store = bagmod.typestore()
    pose = np.array([1.5, -2.0, 0.25, 0.0, 0.0, 0.6, 0.8])
    twist = np.arange(6.0) - 2.5
    ns = 12_345_678_901
    ser = lambda m, t: bytes(store.serialize_cdr(m, t))  # noqa: E731
    assert bagmod.encode_pose_stamped(pose, ns, frame) == ser(
        bagmod.make_pose_stamped(pose, ns, frame), bagmod.POSE_TYPE)
    assert bagmod.encode_twist_stamped(twist, ns, frame) == ser(
        bagmod.make_twist_stamped(twist, ns, frame), bagmod.TWIST_TYPE)
    t = store.types
    for child in ("", "f1", "base_link"):
        odom = t[bagmod.ODOM_TYPE](
            header=_header(ns, frame), child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=bagmod.make_pose_stamped(pose, 0).pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=bagmod.make_twist_stamped(twist, 0).twist, covariance=np.zeros(36)))
        raw = bagmod.encode_odometry(pose, twist, ns, frame, child)
        assert raw == ser(odom, bagmod.ODOM_TYPE)
        st, vals = bagmod.decode_stamped([raw], 6, child_frame=True, skip_doubles=43)
        assert st[0] == ns and np.array_equal(vals[0], twist)
    clock = t[bagmod.CLOCK_TYPE](clock=_time(ns))
    assert bagmod.encode_clock(ns) == ser(clock, bagmod.CLOCK_TYPE)
    assert bagmod.encode_string("héllo") == ser(bagmod.make_string("héllo"), bagmod.STRING_TYPE)


def test_bulk_decode_mixed_frame_lengths():
    poses = np.random.default_rng(1).normal(size=(20, 7))
    raws = [bagmod.encode_pose_stamped(p, 10 * i, "map" if i % 3 else "odom_long")
            for i, p in enumerate(poses)]
    stamps, vals = bagmod.decode_stamped(raws, 7)
    assert np.array_equal(stamps, 10 * np.arange(20)) and np.array_equal(vals, poses)
    with pytest.raises(bagmod.BagError):
        bagmod.decode_stamped([raws[0][:30]], 7)


def test_conversions_round_trip_and_defaults():
    pose = np.array([1, 2, 3, 0, 0, np.sin(0.2), np.cos(0.2)])
    msg = bagmod.make_pose_stamped(np.zeros(7), 0)
    assert np.array_equal(bagmod.pose_from_msg(bagmod.fill_pose(msg, pose)), pose)
    tw = bagmod.make_twist_stamped(np.zeros(6), 0)
    assert np.array_equal(bagmod.twist_from_msg(bagmod.fill_twist(tw, np.arange(6.0))),
                          np.arange(6.0))
    fields = bagmod.status_fields({"commanded": {"kind": "virtual_leader",
                                                "reference": ["vl1", "vl2"], "distance": 3}})
    assert fields["commanded"]["kind"] == 1 and fields["commanded"]["reference"] == "vl1,vl2"
    assert fields["speed_saturated"] is False and fields["formation_error"] == []
    with pytest.raises(bagmod.BagError, match="unknown FollowerStatus"):
        bagmod.status_fields({"no_such_field": 1})
    st = bagmod.make_status({"vehicle": "f2", "formation_error": [0.1, -0.2],
                            "speed_saturated": True}, 5_000_000_001)
    raw = bagmod.typestore().serialize_cdr(st, bagmod.STATUS_TYPE)
    back = bagmod.status_from_msg(bagmod.typestore().deserialize_cdr(raw, bagmod.STATUS_TYPE))
    assert back["stamp_ns"] == 5_000_000_001 and back["vehicle"] == "f2"
    assert back["formation_error"] == [0.1, -0.2] and back["speed_saturated"] is True
    # duck-typed (rclpy-like) object: float sequences become array('d')
    duck = SimpleNamespace(formation_error=None)
    _set_float_seq(duck, "formation_error", [1.0, 2.0])
    assert list(duck.formation_error) == [1.0, 2.0] and not isinstance(duck.formation_error,
                                                                       np.ndarray)


def test_fill_status_on_generated_msg_defs_message():
    msg_mod = pytest.importorskip("msg_defs.msg")
    msg = msg_mod.FollowerStatus()
    bagmod.fill_status(msg, {"vehicle": "f1", "commanded": {"distance": 10.0, "bearing": 0.3},
                            "leader_term_estimate": np.array([25.0, 0.1]),
                            "yaw_rate_saturated": True, "missed_inputs": 3})
    assert msg.commanded.distance == 10.0 and list(msg.leader_term_estimate) == [25.0, 0.1]
    assert msg.yaw_rate_saturated and msg.missed_inputs == 3


def test_recorder_writes_bag_readable_by_anyreader_and_mcap(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path = tmp_path / "bag"
    with bagmod.BagRecorder(path, {"/leader/pose": bagmod.POSE_TYPE}) as bag:
        bag.add_topic("/f1/status", bagmod.STATUS_TYPE)
        bag.add_topic("/f1/status", bagmod.STATUS_TYPE)           # same type: no-op
        with pytest.raises(bagmod.BagError, match="already registered"):
            bag.add_topic("/f1/status", bagmod.POSE_TYPE)
        for k in range(50):
            bag.write_raw("/leader/pose", k * 10, bagmod.encode_pose_stamped(
                np.array([k, 0, 0, 0, 0, 0, 1.0]), k * 10))
            bag.write("/f1/status", k * 10, bagmod.make_status({"vehicle": "f1"}, k * 10))
        bag.flush()
    bag.close()                                                   # idempotent
    with pytest.raises(bagmod.BagError, match="closed"):
        bag.write_raw("/leader/pose", 0, b"")
    with AnyReader([path], default_typestore=bagmod.typestore()) as reader:
        msgs = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert len(msgs) == 100
    assert msgs[-1][1].vehicle == "f1" or msgs[-2][1].vehicle == "f1"
    with open(bag.mcap_path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    xs = [m.pose.position.x for _, ch, _, m in decoded if ch.topic == "/leader/pose"]
    assert xs == list(map(float, range(50)))
    with pytest.raises(bagmod.BagError, match="exists"):
        bagmod.BagRecorder(path, {})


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
    data = bagmod.read_bag(path)
    assert any("metadata.yaml" in p for p in data.problems)
    poses = data.topics["/leader/pose"]
    assert poses.count > 200
    assert (killed - max(poses.log_ns)) * 1e-9 < 1.0 + 0.25
    stamps, vals = bagmod.decode_stamped(poses.data, 7)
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
    setup, result = synthetic_run(duration=0.5, dt=0.05, n_followers=2)
    path = bagmod.write_offline_bag(setup, result, tmp_path / "syn")
    data = bagmod.read_bag(path)
    k = setup.n_steps + 1
    counts = {t: i.count for t, i in data.topics.items()}
    assert counts["/clock"] == k and counts["/f2/status"] == k and counts["/leader/odom"] == k
    assert counts["/formation/run_info"] == 1 and counts["/formation/summary"] == 1
    stamps, vals = bagmod.decode_stamped(data.topics["/f1/pose"].data, 7)
    assert np.array_equal(stamps, np.arange(k) * 50_000_000)
    assert np.allclose(vals, result["poses"][:, 1])
    assert data.topics["/f1/pose"].log_ns == list(stamps)
    import yaml
    info = yaml.safe_load(data.topics["/formation/run_info"].decode(0).data)
    assert info["mode"] == "offline" and info["follower_names"] == ["f1", "f2"]
    assert info["followers"]["f2"]["spec.distance"] == pytest.approx(15.7479, abs=1e-4)


def _library_serialized(msgtype: str, values: np.ndarray, ns: int, frame: str, child: str):
    """CDR of a message built and serialized by rosbags (not by the project's encoders)."""
    store = bagmod.typestore()
    t = store.types
    v = [float(x) for x in values]
    if msgtype == bagmod.POSE_TYPE:
        msg = bagmod.make_pose_stamped(values, ns, frame)
    elif msgtype == bagmod.TWIST_TYPE:
        msg = bagmod.make_twist_stamped(values, ns, frame)
    elif msgtype == bagmod.WRENCH_TYPE:
        vec = t["geometry_msgs/msg/Vector3"]
        msg = t[msgtype](header=_header(ns, frame), wrench=t["geometry_msgs/msg/Wrench"](
            force=vec(x=v[0], y=v[1], z=v[2]), torque=vec(x=v[3], y=v[4], z=v[5])))
    elif msgtype == bagmod.DRIVE_TYPE:
        msg = t[msgtype](header=_header(ns, frame), steering_angle=v[0],
                         steering_angle_velocity=v[1], speed=v[2], acceleration=v[3], jerk=v[4])
    else:
        msg = t[msgtype](
            header=_header(ns, frame), child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=bagmod.make_pose_stamped(values[:7], 0).pose,
                covariance=np.arange(36.0)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=bagmod.make_twist_stamped(values[7:], 0).twist,
                covariance=-np.arange(36.0)))
    return bytes(store.serialize_cdr(msg, msgtype)), msg


@pytest.mark.parametrize("msgtype,n", [(bagmod.POSE_TYPE, 7), (bagmod.TWIST_TYPE, 6),
                                       (bagmod.ODOM_TYPE, 13), (bagmod.WRENCH_TYPE, 6),
                                       (bagmod.DRIVE_TYPE, 5)])
def test_fast_decoder_gives_exactly_what_the_library_decodes(msgtype, n):
    """decode_stamped (kept for speed, scripts/bench_bag_read.py) == rosbags deserialize_cdr."""
    rng = np.random.default_rng(7)
    store = bagmod.typestore()
    frames = ["map", "", "f1/base_link", "abc", "odom_long_frame"]
    raws, want_ns, want = [], [], []
    for i in range(40):
        values = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8)
        ns = int(rng.integers(-2**40, 2**31 * 10**9 - 1))   # int32 seconds
        raw, _ = _library_serialized(msgtype, values, ns, frames[i % 5], frames[(i * 3) % 5])
        msg = store.deserialize_cdr(raw, msgtype)          # what the library decodes
        raws.append(raw)
        want_ns.append(stamp_of(msg))
        if msgtype == bagmod.ODOM_TYPE:
            want.append(np.r_[bagmod.pose_from_msg(msg), bagmod.twist_from_msg(msg)])
        elif msgtype == bagmod.WRENCH_TYPE:
            w = msg.wrench
            want.append([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])
        elif msgtype == bagmod.DRIVE_TYPE:
            want.append([msg.steering_angle, msg.steering_angle_velocity, msg.speed,
                         msg.acceleration, msg.jerk])
        elif msgtype == bagmod.POSE_TYPE:
            want.append(bagmod.pose_from_msg(msg))
        else:
            want.append(bagmod.twist_from_msg(msg))
    if msgtype == bagmod.ODOM_TYPE:
        stamps, p = bagmod.decode_stamped(raws, 7, child_frame=True)
        _, tw = bagmod.decode_stamped(raws, 6, child_frame=True, skip_doubles=43)
        vals = np.hstack([p, tw])
    else:
        stamps, vals = bagmod.decode_stamped(raws, n)
    assert stamps.tolist() == want_ns
    assert np.array_equal(vals, np.array(want))          # bit for bit


def test_status_and_spec_field_lists_come_from_the_msg_definition():
    store = bagmod.typestore()
    status_cls = store.types[bagmod.STATUS_TYPE]
    spec_cls = store.types[bagmod.SPEC_TYPE]
    assert list(bagmod.STATUS_FIELDS) == [f for f in status_cls.__dataclass_fields__
                                          if f not in ("header", "__msgtype__")]
    assert list(bagmod.SPEC_FIELDS) == [f for f in spec_cls.__dataclass_fields__
                                        if f != "__msgtype__" and not f.isupper()]
    groups = (bagmod.STATUS_STRINGS + bagmod.STATUS_SPECS + bagmod.STATUS_ARRAYS
              + bagmod.STATUS_FLOATS + bagmod.STATUS_BOOLS + bagmod.STATUS_INTS)
    assert sorted(groups) == sorted(bagmod.STATUS_FIELDS)
    assert bagmod.STATUS_INTS == ("missed_inputs", "fault_trips")
    from formation_ctrl.slots import SPEC_KINDS, kind_name
    assert {kind_name(v).upper(): v for v in SPEC_KINDS.values()} == bagmod.SPEC_KINDS
    assert bagmod.SPEC_KINDS == {"DISTANCE_BEARING": spec_cls.DISTANCE_BEARING,
                                 "VIRTUAL_LEADER": spec_cls.VIRTUAL_LEADER,
                                 "BODY_OFFSET": spec_cls.BODY_OFFSET,
                                 "PATH_OFFSET": spec_cls.PATH_OFFSET}
    # every field round-trips through make_status / status_from_msg
    full = {"vehicle": "f3", "controller": "c", "missed_inputs": 7, "fault_trips": 2,
            "fault_reason": "test",
            **{k: [1.5, -2.0] for k in bagmod.STATUS_ARRAYS},
            **{k: 0.25 * (i + 1) for i, k in enumerate(bagmod.STATUS_FLOATS)},
            **{k: True for k in bagmod.STATUS_BOOLS},
            **{k: {"kind": 2, "reference": "a,b", "distance": 1.0, "bearing": 2.0,
                   "elevation": 3.0, "offset": [4.0, 5.0, 6.0]} for k in bagmod.STATUS_SPECS}}
    raw = store.serialize_cdr(bagmod.make_status(full, 42), bagmod.STATUS_TYPE)
    back = bagmod.status_from_msg(store.deserialize_cdr(raw, bagmod.STATUS_TYPE))
    assert back == {"stamp_ns": 42, **full}


def test_step_stamp_ns():
    assert step_stamp_ns(3, 0.01) == 30_000_000
    assert np.array_equal(step_stamp_ns(np.arange(3), 0.1), [0, 100_000_000, 200_000_000])


def test_flipped_payload_byte_skips_its_chunk_by_crc_and_evaluates_the_rest(tmp_path):
    """Issue 15 item 7: chunks carry a CRC; a chunk that fails it is skipped with a warning
    naming it (byte offset, topics), and the rest of the bag is read and evaluated."""
    import struct

    from formation_ctrl.evaluation import evaluate
    setup, result = synthetic_run(duration=6.0, dt=0.01, n_followers=3)
    path = bagmod.write_offline_bag(setup, result, tmp_path / "syn")
    mcap_file = next(path.glob("*.mcap"))
    buf = bytearray(mcap_file.read_bytes())
    chunks = chunk_offsets(bytes(buf))
    assert len(chunks) >= 3
    crc = struct.unpack_from("<I", buf, chunks[1] + 9 + 24)[0]
    assert crc != 0                                            # the writer stores the CRC
    size = struct.unpack_from("<Q", buf, chunks[1] + 9 + 28 + 4)[0]
    records = chunks[1] + 9 + 28 + 4 + 8                       # uncompressed chunk data
    buf[records + size - 3] ^= 0xFF                            # inside the last message's payload
    mcap_file.write_bytes(bytes(buf))
    data = bagmod.read_bag(path)
    (problem,) = [p for p in data.problems if f"chunk at byte {chunks[1]}" in p]
    assert "crc" in problem.lower() and "topics /" in problem and "/f1/pose" in problem
    intact = bagmod.read_bag(tmp_path / "syn", topics=["/f1/pose"]).topics["/f1/pose"].count
    assert 0 < intact < setup.n_steps + 1                      # the others are kept
    ev = evaluate(path)
    assert any(f"chunk at byte {chunks[1]}" in p for p in ev.report["problems"])
    assert ev.report["run"]["t_end"] == pytest.approx(6.0)


def test_metadata_file_paths_must_stay_inside_the_bag(tmp_path):
    """Issue 15 item 7: relative_file_paths leading out of the bag directory are refused."""
    import shutil

    import yaml

    from formation_ctrl.evaluation import EvaluationError, evaluate
    setup, result = synthetic_run(duration=0.5, dt=0.05, n_followers=1)
    src = bagmod.write_offline_bag(setup, result, tmp_path / "src")
    shutil.copy(next(src.glob("*.mcap")), tmp_path / "x.mcap")     # a file outside the bag
    bag_dir = tmp_path / "a" / "bag"
    shutil.copytree(src, bag_dir)
    for name in ("../../x.mcap", "/etc/passwd", "sub/../../../x.mcap"):
        meta = yaml.safe_load((src / "metadata.yaml").read_text())
        meta["rosbag2_bagfile_information"]["relative_file_paths"] = [name]
        (bag_dir / "metadata.yaml").write_text(yaml.safe_dump(meta))
        with pytest.raises(bagmod.BagReadError, match="outside the bag directory"):
            bagmod.read_bag(bag_dir)
        with pytest.raises(EvaluationError, match="outside the bag directory"):
            evaluate(bag_dir)
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = ["./src.mcap"]
    (bag_dir / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert bagmod.read_bag(bag_dir).topics["/f1/pose"].count == setup.n_steps + 1


def _rewrite(plain, dst: Path, how: str) -> Path:
    """The messages of ``plain`` (BagData) written again, compressed as ``how`` says."""
    if how == "lz4 chunks":                       # a bare .mcap with lz4 chunks (mcap library)
        from mcap.writer import CompressionType, Writer
        with open(dst.with_suffix(".mcap"), "wb") as f:
            w = Writer(f, compression=CompressionType.LZ4, chunk_size=64 * 1024)
            w.start("ros2", "test")
            ids = {}
            for name, t in plain.topics.items():
                sid = w.register_schema(t.msgtype, "ros2msg", t.msgdef.encode())
                ids[name] = w.register_channel(name, "cdr", sid)
            for ns, name, raw in plain.messages():
                w.add_message(ids[name], ns, raw, ns)
            w.finish()
        return dst.with_suffix(".mcap")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    w = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression({"zstd chunks": CompressionMode.STORAGE, "zstd file": CompressionMode.FILE,
                       "zstd messages": CompressionMode.MESSAGE}[how], CompressionFormat.ZSTD)
    w.open()
    conns = {name: w.add_connection(name, t.msgtype, typestore=bagmod.typestore())
             for name, t in plain.topics.items()}
    for ns, name, raw in plain.messages():
        w.write(conns[name], ns, raw)
    w.close()
    return dst


@pytest.fixture(scope="module")
def plain_bag(tmp_path_factory):
    """A 2 s synthetic run's uncompressed bag: (its data, the final figures of its evaluation
    per follower)."""
    from formation_ctrl.evaluation import evaluate
    setup, result = synthetic_run(duration=2.0, dt=0.01, n_followers=2)
    path = bagmod.write_offline_bag(setup, result, tmp_path_factory.mktemp("plain") / "plain")
    finals = {f: r["final"] for f, r in evaluate(path).report["followers"].items()}
    return bagmod.read_bag(path), finals


@pytest.mark.parametrize("how", ["zstd chunks", "lz4 chunks", "zstd file", "zstd messages"])
def test_compressed_bags_read_like_the_plain_one(tmp_path, how, plain_bag):
    """Issue 15 item 7: zstd / lz4 chunks and rosbag2's zstd file and message compression (as
    ``ros2 bag record --compression-mode file|message`` writes them) read and evaluate."""
    from formation_ctrl.evaluation import evaluate
    plain, want = plain_bag
    path = _rewrite(plain, tmp_path / "packed", how)
    if how == "zstd file":
        assert [f.name for f in path.iterdir() if "mcap" in f.name] == ["packed.mcap.zstd"]
    data = bagmod.read_bag(path)
    assert data.problems == []
    assert {n: (t.log_ns, t.data) for n, t in data.topics.items()} == {
        n: (t.log_ns, t.data) for n, t in plain.topics.items()}
    got = evaluate(path).report["followers"]
    assert {f: r["final"] for f, r in got.items()} == want


def test_truncated_zstd_file_bag_reads_what_precedes_the_cut(tmp_path):
    setup, result = synthetic_run(duration=8.0, dt=0.01, n_followers=3)   # several 1 MiB chunks
    plain = bagmod.read_bag(bagmod.write_offline_bag(setup, result, tmp_path / "plain"))
    path = _rewrite(plain, tmp_path / "packed", "zstd file")
    packed = path / "packed.mcap.zstd"
    packed.write_bytes(packed.read_bytes()[: packed.stat().st_size * 6 // 10])
    data = bagmod.read_bag(path)
    assert any("zstd" in p for p in data.problems) and any("truncated" in p for p in data.problems)
    assert 0 < data.topics["/f1/pose"].count < plain.topics["/f1/pose"].count
