"""Recordings (`sens_ros.recording`): what BagWriter / write_run write, read independently.

* a write_run bag reads back with the same values through `read_run`, `rosbags` (AnyReader,
  types registered from the bag's schema texts) and mcap's own reader with mcap-ros2-support;
* custom (sens_msgs) types round-trip the same way;
* layout: profile ros2, ros2msg schemas with their dependencies, cdr channels with offered
  QoS, Statistics, the `sensplan` record with every key, the `rosbag2` record as metadata.yaml;
* values known after the run (a live run's start) come in a second, whole `sensplan` record;
* a bag cut at 60 % (and one whose writer was killed) reads up to its last whole chunk;
* a full disk (a file size limit) gives a clear error and a bag that reads back.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import Quaternion
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos
from sensor_msgs.msg import JointState

from sens_core.payload import NOMINAL
from sens_core.robot import EE_FRAME, URDF_REPO_PATH
from sens_msgs.msg import BezierTrajectory, PayloadParameters
from sens_ros.bag_reader import read_run
from sens_ros.recording import (
    RUN_TOPICS,
    SENSPLAN_KEYS,
    START_KEY,
    BagWriter,
    message_definition,
    run_metadata,
    type_hash,
    write_run,
)

N_STATES = 2201  # Traj1 at 1 kHz
N_TF = 221  # /tf at 100 Hz over 2.2 s
N_MESSAGES = 4 * N_STATES - 3 + N_TF + 2  # the run's topics, /tf, /robot_description, /tf_static
LATCHED = {"/robot_description", "/tf_static"}
METADATA = run_metadata("traj1", [0.45, 0.3, 0.3], 2.2, NOMINAL, sample=7, seed=3, method="opt")
WRITTEN = {**METADATA, START_KEY: "0"}  # write_run's: the run starts at its first state


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A synthetic Traj1-sized run (a Rollout's shapes) and its bag."""
    rng = np.random.default_rng(5)
    arrays = {
        "t": 1e-3 * np.arange(N_STATES),
        "q": rng.normal(size=(N_STATES, 7)),
        "v": rng.normal(size=(N_STATES, 7)),
        "tau": rng.normal(size=(N_STATES - 1, 7)),
        "reference": rng.normal(size=(N_STATES - 1, 19)),
        "ee_state": rng.normal(size=(N_STATES - 1, 7)),
    }
    path = write_run(tmp_path_factory.mktemp("bags") / "run.mcap", **arrays, metadata=METADATA)
    return path, arrays


def _rosbags(path) -> dict:
    """topic -> list of messages deserialised by rosbags from the bag's own schema texts."""
    out: dict[str, list] = {}
    with AnyReader([Path(path)]) as reader:
        for connection in reader.connections:
            assert connection.msgdef.data == message_definition(connection.msgtype)
            assert reader.typestore.hash_rihs01(connection.msgtype) == type_hash(connection.msgtype)
        for connection, _, raw in reader.messages():
            out.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return out


def _mcap_ros2(path) -> dict:
    """topic -> list of messages decoded by mcap's reader (summary, seeking) + mcap-ros2-support."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(decoded)
    return out


def test_write_run_reads_back_the_same_through_rosbags_and_mcap_ros2(run):
    path, a = run
    got = read_run(path)
    assert got["complete"]
    topics = got["topics"]
    js = topics["/joint_states"]
    assert js["type"] == "sensor_msgs/msg/JointState" and len(js["names"]) == 7
    stamps = np.round(a["t"] * 1e9).astype(np.int64)
    np.testing.assert_array_equal(js["stamp_ns"], stamps)
    np.testing.assert_array_equal(js["log_time_ns"], stamps)
    np.testing.assert_array_equal(js["position"], a["q"])
    np.testing.assert_array_equal(js["velocity"], a["v"])
    np.testing.assert_array_equal(js["effort"], np.vstack([np.zeros(7), a["tau"]]))  # last applied
    for topic, key in (
        ("/effort_commands", "tau"),
        ("/sens_controller/reference", "reference"),
        ("/sens_controller/ee_state", "ee_state"),
    ):
        np.testing.assert_array_equal(topics[topic]["data"], a[key])
        np.testing.assert_array_equal(topics[topic]["log_time_ns"], stamps[:-1])

    by_rosbags, by_mcap = _rosbags(path), _mcap_ros2(path)
    assert set(by_rosbags) == set(by_mcap) == set(topics)
    for other in (by_rosbags, by_mcap):
        states = other["/joint_states"]
        for key in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(np.array([getattr(m, key) for m in states]), js[key])
        assert [list(m.name) for m in states] == [js["names"]] * N_STATES
        np.testing.assert_array_equal(
            [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in states], stamps
        )
        for topic in ("/effort_commands", "/sens_controller/reference"):
            np.testing.assert_array_equal([m.data for m in other[topic]], topics[topic]["data"])


def test_custom_types_round_trip(tmp_path):
    traj = BezierTrajectory(ee_frame=EE_FRAME, joint_names=["a", "b"], dimension=6, degree=7)
    traj.header.stamp.sec, traj.header.frame_id = 12, "panda_link0"
    traj.reference_orientation = Quaternion(x=0.0, y=1.0, z=0.0, w=0.0)
    traj.segment_durations, traj.control_points = [0.5, 1.7], [math.pi, -1.0, 2e-9]
    traj.tbar_kind, traj.tbar, traj.integral_action = BezierTrajectory.TBAR_WAYPOINT, 1.2, True
    traj.friction_compensation = [0.0] * 14  # as trajectory_to_msg fills it (the .msg says why)
    payload = PayloadParameters(frame_id=EE_FRAME, values=NOMINAL.tolist(), delta=[0.1] * 10)
    path = tmp_path / "custom.mcap"
    with BagWriter(path, METADATA) as bag:
        bag.write("/trajectory", traj, 5)
        bag.write("/payload", payload, 6)
    for decoded in (_rosbags(path), _mcap_ros2(path)):
        t, p = decoded["/trajectory"][0], decoded["/payload"][0]
        assert (t.header.stamp.sec, t.header.frame_id, t.ee_frame) == (12, "panda_link0", EE_FRAME)
        assert list(t.joint_names) == ["a", "b"] and (t.dimension, t.degree) == (6, 7)
        assert (t.reference_orientation.y, t.tbar_kind, t.tbar, t.integral_action) == (
            1.0,
            1,
            1.2,
            True,
        )
        assert list(t.control_points) == [math.pi, -1.0, 2e-9]
        assert list(p.values) == NOMINAL.tolist() and list(p.delta) == [0.1] * 10
    assert "MSG: geometry_msgs/Quaternion" in message_definition("sens_msgs/msg/BezierTrajectory")


def test_layout_schemas_channels_statistics_and_metadata(run):
    path, _ = run
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {
        "sensor_msgs/msg/JointState",
        "std_msgs/msg/Float64MultiArray",
        "std_msgs/msg/String",
        "tf2_msgs/msg/TFMessage",
    }
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == message_definition(name)
    js_text = schemas["sensor_msgs/msg/JointState"].data.decode()
    for dep in ("std_msgs/Header", "builtin_interfaces/Time"):
        assert js_text.count(f"\nMSG: {dep}\n") == 1
    array_text = schemas["std_msgs/msg/Float64MultiArray"].data.decode()
    for dep in ("std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension"):
        assert array_text.count(f"\nMSG: {dep}\n") == 1

    channels = {c.topic: c for c in summary.channels.values()}
    counts = summary.statistics.channel_message_counts
    assert {t: counts[c.id] for t, c in channels.items()} == {
        "/joint_states": N_STATES,
        "/effort_commands": N_STATES - 1,
        "/sens_controller/reference": N_STATES - 1,
        "/sens_controller/ee_state": N_STATES - 1,
        "/tf": N_TF,
        "/robot_description": 1,
        "/tf_static": 1,
    }
    assert summary.statistics.message_count == N_MESSAGES
    assert len(summary.chunk_indexes) > 3  # small chunks
    for topic, channel in channels.items():
        assert channel.message_encoding == "cdr"
        (offer,) = parse_qos(channel.metadata["offered_qos_profiles"])
        durability = "TRANSIENT_LOCAL" if topic in LATCHED else "VOLATILE"
        assert offer.reliability.name == "RELIABLE" and offer.durability.name == durability
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")

    assert records["sensplan"] == WRITTEN
    assert set(SENSPLAN_KEYS) <= set(records["sensplan"])
    assert records["sensplan"]["urdf"] == URDF_REPO_PATH
    assert records["sensplan"]["target"] == "0.45 0.3 0.3"
    assert np.fromstring(records["sensplan"]["payload"], sep=" ").tolist() == NOMINAL.tolist()

    info = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == (9, "mcap", "jazzy")
    assert info["message_count"] == summary.statistics.message_count
    assert info["duration"]["nanoseconds"] == round(2.2e9)
    assert info["custom_data"] == WRITTEN


def test_values_known_after_the_run_come_in_a_second_whole_sensplan_record(tmp_path):
    """A live run's start: the first record stays as it was (what a crash leaves), the last
    one and the rosbag2 custom_data have every value, and rosbags reads the bag as before."""
    path = tmp_path / "live.mcap"
    with BagWriter(path, METADATA) as bag:
        bag.write("/joint_states", JointState(), 635_000_000)
        with pytest.raises(ValueError, match="strings"):
            bag.update_metadata({START_KEY: 635_000_000})
        bag.update_metadata({START_KEY: "635000000"})
    with open(path, "rb") as f:
        records = [(m.name, m.metadata) for m in make_reader(f).iter_metadata()]
    complete = {**METADATA, START_KEY: "635000000"}
    assert records[:2] == [("sensplan", METADATA), ("sensplan", complete)]
    assert records[2][0] == "rosbag2" and len(records) == 3
    assert yaml.safe_load(records[2][1]["serialized_metadata"])["custom_data"] == complete
    assert read_run(path)["metadata"] == complete
    with AnyReader([path]) as reader:
        assert reader.message_count == 1 and reader.start_time == 635_000_000


def test_rosbag2_record_is_a_valid_metadata_yaml(run, tmp_path):
    """The `rosbag2` record, written out as metadata.yaml, opens as a rosbag2 directory."""
    path, _ = run
    with open(path, "rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    info = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    shutil.copy(path, tmp_path / path.name)
    (tmp_path / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    with AnyReader([tmp_path]) as reader:  # checks the type hashes against the schema texts
        assert reader.message_count == N_MESSAGES
        assert {c.topic: c.msgcount for c in reader.connections}["/joint_states"] == N_STATES
        assert all(c.digest.startswith("RIHS01_") for c in reader.connections)


def _messages_of_whole_chunks(path, size: int) -> int:
    """Messages in the chunks of `path` that lie wholly in its first `size` bytes."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        total = 0
        for index in summary.chunk_indexes:
            if index.chunk_start_offset + index.chunk_length <= size:
                f.seek(index.chunk_start_offset + 9)  # opcode, length
                chunk = Chunk.read(ReadDataStream(f))
                total += sum(isinstance(r, Message) for r in breakup_chunk(chunk, True))
    return total


def test_truncated_bag_reads_up_to_its_last_whole_chunk(run, tmp_path):
    path, a = run
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.6 * len(data))])
    expected = _messages_of_whole_chunks(path, int(0.6 * len(data)))
    assert 0 < expected < N_MESSAGES

    got = read_run(cut)
    assert not got["complete"]
    assert got["metadata"] == WRITTEN  # written first
    n_read = sum(len(t["log_time_ns"]) for t in got["topics"].values())
    assert n_read == expected
    full = read_run(path)["topics"]
    for topic in got["topics"].keys() & RUN_TOPICS:  # a prefix of each topic
        columns = got["topics"][topic]
        n = len(columns["log_time_ns"])
        key = "position" if topic == "/joint_states" else "data"
        np.testing.assert_array_equal(columns[key], full[topic][key][:n])


WRITER = """
import sys, time
from std_msgs.msg import Float64MultiArray
from sens_core.payload import NOMINAL
from sens_ros.recording import BagWriter, run_metadata
bag = BagWriter(sys.argv[1], run_metadata("crash", [0, 0, 0], 1.0, NOMINAL))
for k in range(20000):
    bag.write("/effort_commands", Float64MultiArray(data=[float(k)] * 7), k * 1_000_000)
print("written", flush=True)
time.sleep(60)
"""


def test_bag_of_a_killed_writer_reads_its_whole_chunks(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"written"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    got = read_run(path)
    assert not got["complete"] and got["metadata"]["case"] == "crash"
    data = got["topics"]["/effort_commands"]["data"]
    assert 18000 < len(data) < 20000  # all but the open chunk (about 1600 messages)
    np.testing.assert_array_equal(data[:, 0], np.arange(len(data)))


FULL_DISK = """
import resource, signal, sys, time
import rclpy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray
from sens_core.payload import NOMINAL
from sens_ros.recorder import TopicRecorder
from sens_ros.recording import BagError, BagWriter, run_metadata
context = rclpy.Context()  # before the limit: DDS's shared memory files must not hit it
rclpy.init(context=context, domain_id=int(sys.argv[3]))
topics = [("/effort_commands", Float64MultiArray)]
recorder = TopicRecorder(None, topics, "full_disk_recorder", context=context)
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), resource.RLIM_INFINITY))
meta = run_metadata("full", [0, 0, 0], 1.0, NOMINAL)
try:
    with BagWriter(sys.argv[1] + "/direct.mcap", meta) as bag:
        for k in range(20000):
            bag.write("/effort_commands", Float64MultiArray(data=[float(k)] * 7), k * 1_000_000)
except BagError as err:
    print("direct:", err)
bag = BagWriter(sys.argv[1] + "/recorder.mcap", meta)
recorder.record(bag)
sent_ns = time.time_ns() + 10**12
for k in range(20000):  # what a take hands on
    data = serialize_message(Float64MultiArray(data=[float(k)] * 7))
    recorder._on_message("/effort_commands", "std_msgs/msg/Float64MultiArray", data, sent_ns)
print("recorder:", recorder.error, bag.closed, recorder.counts["/effort_commands"])
recorder.destroy_node()
rclpy.shutdown(context=context)
"""


def test_full_disk_gives_a_clear_error_and_a_readable_bag(tmp_path):
    """Writes past a file size limit fail as on a full disk: BagError names the file and the
    cause, the recorder node keeps the error and lives on, and both bags read back."""
    limit = 150_000
    domain = 100 + os.getpid() % 100  # no messages are sent; the node just needs a context
    out = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(tmp_path), str(limit), str(domain)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(": ", 1) for line in out.stdout.splitlines() if ": " in line)
    assert "cannot write" in lines["direct"] and "File too large" in lines["direct"]
    error, closed, written = lines["recorder"].rsplit(" ", 2)
    assert "recorder.mcap" in error and closed == "True"
    for name in ("direct.mcap", "recorder.mcap"):
        assert (tmp_path / name).stat().st_size <= limit
        got = read_run(tmp_path / name)
        assert not got["complete"] and got["metadata"]["case"] == "full"
        data = got["topics"]["/effort_commands"]["data"]
        assert 0 < len(data) <= int(written if name == "recorder.mcap" else 20000)
        np.testing.assert_array_equal(data[:, 0], np.arange(len(data)))


def test_metadata_is_checked(tmp_path):
    with pytest.raises(ValueError, match="lacks"):
        BagWriter(tmp_path / "x.mcap", {"case": "traj1"})
    with pytest.raises(ValueError, match="strings"):
        BagWriter(tmp_path / "x.mcap", {**METADATA, "seed": 3})
