"""Tests of fleet_bag: rosbag2/MCAP writer + fast reader."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fleet_bag import (
    BagContentError,
    BagError,
    BagCorruptError,
    BagNotFoundError,
    BagWriteError,
    BagWriter,
    QosSpec,
    open_bag,
)
from fleet_bag.typesupport import jazzy_typestore

#: the package's source folder, for the child process of test_sigkilled_writer_leaves_readable_bag
#: (conftest.py puts it on this process's sys.path)
_PKG = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'fleet_bag'

TS = jazzy_typestore()
T = TS.types


def stamp(ns: int) -> Any:
    return T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int, frame: str = 'map') -> Any:
    return T['std_msgs/msg/Header'](stamp=stamp(ns), frame_id=frame)


def v3(x: float, y: float, z: float) -> Any:
    return T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def cdr(msg: Any) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


FRAMES = ['map', 'vessel_1/base_link', '', 'odom_xyz']  # various string lengths / paddings
N = 50
BASE = 1_700_000_000_000_000_000


def make_msgs() -> dict[str, tuple[str, list[Any]]]:
    vec, twist, wrench, accel, clock, odom, pose, joints, ragged = [], [], [], [], [], [], [], [], []
    for i in range(N):
        ns = BASE + i * 10_000_000
        fr = FRAMES[i % len(FRAMES)]
        vec.append(T['geometry_msgs/msg/Vector3Stamped'](header=header(ns, fr), vector=v3(i, -i * 0.5, 1e-3 * i)))
        twist.append(
            T['geometry_msgs/msg/TwistStamped'](
                header=header(ns, fr),
                twist=T['geometry_msgs/msg/Twist'](linear=v3(1.0 + i, 2.0, 3.0), angular=v3(0.0, 0.0, -0.1 * i)),
            )
        )
        wrench.append(
            T['geometry_msgs/msg/WrenchStamped'](
                header=header(ns, fr),
                wrench=T['geometry_msgs/msg/Wrench'](force=v3(10.0 * i, 0.0, 0.0), torque=v3(0.0, 0.0, 5.0)),
            )
        )
        accel.append(
            T['geometry_msgs/msg/AccelStamped'](
                header=header(ns, fr),
                accel=T['geometry_msgs/msg/Accel'](linear=v3(0.1, 0.2, 0.3), angular=v3(0.0, 0.0, i)),
            )
        )
        clock.append(T['rosgraph_msgs/msg/Clock'](clock=stamp(ns)))
        cov = np.arange(36, dtype=np.float64) + i
        odom.append(
            T['nav_msgs/msg/Odometry'](
                header=header(ns, fr),
                child_frame_id=f'vessel_{i % 3}',
                pose=T['geometry_msgs/msg/PoseWithCovariance'](
                    pose=T['geometry_msgs/msg/Pose'](
                        position=T['geometry_msgs/msg/Point'](x=float(i), y=2.0 * i, z=0.0),
                        orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    covariance=cov,
                ),
                twist=T['geometry_msgs/msg/TwistWithCovariance'](
                    twist=T['geometry_msgs/msg/Twist'](linear=v3(1.0, 0.0, 0.0), angular=v3(0.0, 0.0, 0.0)),
                    covariance=cov * 2,
                ),
            )
        )
        js = T['sensor_msgs/msg/JointState']
        joints.append(js(header=header(ns, fr), name=['thetahat', 'thetahat_dot', 'kappa'],
                         position=np.array([i * 0.5, -0.0 if i % 2 else 1e-300, -i / 3.0]),
                         velocity=np.zeros(0), effort=np.zeros(0)))
        ragged.append(js(header=header(ns, fr), name=[f'j{k}' for k in range(i % 3)],
                         position=np.arange(i % 3, dtype=np.float64) + i, velocity=np.zeros(0), effort=np.zeros(0)))
        pose.append(
            T['geometry_msgs/msg/PoseArray'](
                header=header(ns, fr),
                poses=[T['geometry_msgs/msg/Pose'](
                    position=T['geometry_msgs/msg/Point'](x=float(k), y=0.0, z=0.0),
                    orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
                ) for k in range(i % 3)],
            )
        )
    return {
        '/vessel_1/error': ('geometry_msgs/msg/Vector3Stamped', vec),
        '/vessel_1/cmd_vel': ('geometry_msgs/msg/TwistStamped', twist),
        '/vessel_1/wrench': ('geometry_msgs/msg/WrenchStamped', wrench),
        '/vessel_1/accel': ('geometry_msgs/msg/AccelStamped', accel),
        '/clock': ('rosgraph_msgs/msg/Clock', clock),
        '/vessel_1/odom': ('nav_msgs/msg/Odometry', odom),
        '/formation/poses': ('geometry_msgs/msg/PoseArray', pose),
        '/vessel_1/named': ('sensor_msgs/msg/JointState', joints),
        '/vessel_1/ragged': ('sensor_msgs/msg/JointState', ragged),
    }


QOS = {
    '/clock': QosSpec(reliability='best_effort', durability='volatile', history='keep_last', depth=1),
    '/formation/poses': QosSpec(reliability='reliable', durability='transient_local', history='keep_all', depth=0),
}
META = {'scenario': 'line_formation_3', 'software_version': '0.3.1+g1234abc', 'graph': 'a -> b\nb -> c: "x"'}
SCENARIO = b'scenario:\n  name: line_formation_3\n  vessels: 3\n'


@pytest.fixture(scope='module')
def msgs() -> dict[str, tuple[str, list[Any]]]:
    return make_msgs()


def write_bag(path: Path, msgs: dict[str, tuple[str, list[Any]]], **kw: Any) -> Path:
    with BagWriter(path, metadata=META, attachments={'scenario.yaml': SCENARIO}, **kw) as w:
        for topic, (msgtype, _) in msgs.items():
            w.add_topic(topic, msgtype, QOS.get(topic, QosSpec()))
        for i in range(N):
            for j, (topic, (_, lst)) in enumerate(msgs.items()):
                w.write(topic, BASE + i * 10_000_000 + j, cdr(lst[i]), publish_time_ns=BASE + i * 10_000_000)
    return path


@pytest.fixture(scope='module')
def bag_dir(tmp_path_factory: pytest.TempPathFactory, msgs: dict[str, tuple[str, list[Any]]]) -> Path:
    return write_bag(tmp_path_factory.mktemp('bags') / 'run_001', msgs)


def test_layout_on_disk(bag_dir: Path) -> None:
    assert sorted(p.name for p in bag_dir.iterdir()) == ['metadata.yaml', 'run_001_0.mcap']


def test_metadata_yaml_v9(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    doc = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    assert list(info) == [
        'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode',
        'relative_file_paths', 'files', 'custom_data', 'ros_distro',
    ]
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['relative_file_paths'] == ['run_001_0.mcap']
    assert info['message_count'] == N * len(msgs)
    assert info['starting_time']['nanoseconds_since_epoch'] == BASE
    last = BASE + (N - 1) * 10_000_000 + len(msgs) - 1
    assert info['duration']['nanoseconds'] == last - BASE
    assert info['files'] == [{
        'path': 'run_001_0.mcap',
        'starting_time': {'nanoseconds_since_epoch': BASE},
        'duration': {'nanoseconds': last - BASE},
        'message_count': N * len(msgs),
    }]
    assert info['custom_data'] == META
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == set(msgs)
    clk = topics['/clock']
    assert clk['message_count'] == N
    tm = clk['topic_metadata']
    assert tm['type'] == 'rosgraph_msgs/msg/Clock'
    assert tm['serialization_format'] == 'cdr'
    assert tm['type_description_hash'] == TS.hash_rihs01('rosgraph_msgs/msg/Clock')
    assert tm['type_description_hash'].startswith('RIHS01_')
    # v9: a YAML list of mappings with string policies (not a string as in v<=8)
    assert tm['offered_qos_profiles'] == [{
        'history': 'keep_last', 'depth': 1, 'reliability': 'best_effort', 'durability': 'volatile',
        'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807},
        'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False,
    }]


def test_mcap_library_reads_it(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    path = bag_dir / 'run_001_0.mcap'
    with path.open('rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        header = reader.get_header()
        assert header.profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == N * len(msgs)
        assert summary.statistics.attachment_count == 1
        schemas = {s.name: s for s in summary.schemas.values()}
        sch = schemas['geometry_msgs/msg/TwistStamped']
        assert sch.encoding == 'ros2msg'
        text = sch.data.decode()
        assert text.startswith('std_msgs/Header header\ngeometry_msgs/Twist twist\n')
        assert '=' * 80 + '\nMSG: std_msgs/Header\n' in text
        assert 'MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec' in text
        assert 'MSG: geometry_msgs/Vector3\n' in text
        chans = {c.topic: c for c in summary.channels.values()}
        clk = chans['/clock']
        assert clk.message_encoding == 'cdr'
        assert clk.metadata['topic_type_hash'] == TS.hash_rihs01('rosgraph_msgs/msg/Clock')
        qos = yaml.safe_load(clk.metadata['offered_qos_profiles'])
        assert qos[0]['reliability'] == 'best_effort' and qos[0]['depth'] == 1
        metas = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metas['fleet_bag'] == META
        ser = yaml.safe_load(metas['rosbag2']['serialized_metadata'])
        assert ser['version'] == 9 and ser['message_count'] == N * len(msgs)
        atts = {a.name: a for a in reader.iter_attachments()}
        assert atts['scenario.yaml'].data == SCENARIO
        assert atts['scenario.yaml'].media_type == 'application/yaml'
        got = [(ch.topic, msg.log_time, msg.data) for _, ch, msg in reader.iter_messages(topics=['/vessel_1/cmd_vel'])]
    assert len(got) == N
    assert got[7][2] == cdr(msgs['/vessel_1/cmd_vel'][1][7])
    assert got[7][1] == BASE + 7 * 10_000_000 + 1
    with path.open('rb') as fh:  # record-by-record stream read, all CRCs checked
        assert sum(1 for _ in StreamReader(fh, validate_crcs=True).records) > N * len(msgs)


def test_rosbags_reader_reads_it(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    from rosbags.rosbag2 import Reader

    with Reader(bag_dir) as reader:
        assert reader.message_count == N * len(msgs)
        conns = {c.topic: c for c in reader.connections}
        assert conns['/vessel_1/wrench'].msgtype == 'geometry_msgs/msg/WrenchStamped'
        assert conns['/vessel_1/wrench'].msgcount == N
        q = conns['/formation/poses'].ext.offered_qos_profiles[0]  # type: ignore[union-attr]
        assert q.durability.name == 'TRANSIENT_LOCAL' and q.history.name == 'KEEP_ALL'
        got = [
            TS.deserialize_cdr(raw, c.msgtype)
            for c, _, raw in reader.messages(connections=[conns['/vessel_1/wrench']])
        ]
    assert [m.wrench.force.x for m in got] == [10.0 * i for i in range(N)]  # type: ignore[attr-defined]


def test_round_trip_messages(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    bag = open_bag(bag_dir)
    assert not bag.truncated and bag.truncated_at is None
    assert set(bag.topics) == set(msgs)
    for topic, (msgtype, lst) in msgs.items():
        info = bag.topics[topic]
        assert info.msgtype == msgtype and info.count == N
        assert info.type_hash == TS.hash_rihs01(msgtype)
        assert 'MSG: std_msgs/Header' in info.msgdef or topic == '/clock'
    seen = list(bag.messages())
    assert len(seen) == N * len(msgs)
    times = [t for _, t, _ in seen]
    assert times == sorted(times)
    odoms = [m for tp, _, m in seen if tp == '/vessel_1/odom']
    assert [o.child_frame_id for o in odoms[:3]] == ['vessel_0', 'vessel_1', 'vessel_2']
    assert odoms[5].pose.pose.position.y == 10.0
    np.testing.assert_array_equal(odoms[5].pose.covariance, np.arange(36) + 5)
    poses = [m for tp, _, m in bag.messages(['/formation/poses'])]
    assert [len(p.poses) for p in poses[:4]] == [0, 1, 2, 0]
    raw = list(bag.raw_messages(['/clock']))
    assert raw[3] == ('/clock', BASE + 3 * 10_000_000 + 4, cdr(msgs['/clock'][1][3]))


def test_qos_metadata_attachments_round_trip(bag_dir: Path) -> None:
    bag = open_bag(bag_dir)
    assert bag.topics['/clock'].offered_qos == (QOS['/clock'],)
    assert bag.topics['/formation/poses'].offered_qos == (QOS['/formation/poses'],)
    assert bag.topics['/vessel_1/error'].offered_qos == (QosSpec(),)
    assert bag.metadata == META
    assert bag.attachments == {'scenario.yaml': SCENARIO}
    assert bag.rosbag2_metadata is not None and bag.rosbag2_metadata['version'] == 9
    # a single .mcap file opens too (metadata from MCAP records only)
    single = open_bag(bag_dir / 'run_001_0.mcap')
    assert single.metadata == META and single.attachments == {'scenario.yaml': SCENARIO}
    assert single.topics['/clock'].offered_qos == (QOS['/clock'],)
    assert single.rosbag2_metadata is not None and single.rosbag2_metadata['message_count'] == len(make_msgs()) * N


def test_read_arrays_matches_rosbags(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    bag = open_bag(bag_dir)
    ns = np.array([BASE + i * 10_000_000 for i in range(N)], dtype=np.int64)

    a = bag.read_arrays('/vessel_1/error', ['stamp_ns', 'x', 'y', 'z', 'header.frame_id', 'log_time_ns'])
    vec = msgs['/vessel_1/error'][1]
    np.testing.assert_array_equal(a['stamp_ns'], ns)
    assert a['x'].dtype == np.float64
    np.testing.assert_array_equal(a['x'], [m.vector.x for m in vec])
    np.testing.assert_array_equal(a['y'], [m.vector.y for m in vec])
    np.testing.assert_array_equal(a['z'], [m.vector.z for m in vec])
    assert list(a['header.frame_id']) == [FRAMES[i % 4] for i in range(N)]
    np.testing.assert_array_equal(a['log_time_ns'], ns)

    tw = bag.read_arrays('/vessel_1/cmd_vel', ['linear.x', 'angular.z', 'publish_time_ns'])
    np.testing.assert_array_equal(tw['linear.x'], [1.0 + i for i in range(N)])
    np.testing.assert_allclose(tw['angular.z'], [-0.1 * i for i in range(N)], rtol=0, atol=0)
    np.testing.assert_array_equal(tw['publish_time_ns'], ns)
    with pytest.raises(BagContentError, match='ambiguous'):
        bag.read_arrays('/vessel_1/cmd_vel', ['x'])

    wr = bag.read_arrays('/vessel_1/wrench', ['force.x', 'torque.z'])
    np.testing.assert_array_equal(wr['force.x'], [10.0 * i for i in range(N)])
    np.testing.assert_array_equal(wr['torque.z'], np.full(N, 5.0))
    ac = bag.read_arrays('/vessel_1/accel', ['stamp_ns', 'accel.angular.z'])
    np.testing.assert_array_equal(ac['accel.angular.z'], np.arange(N, dtype=float))
    ck = bag.read_arrays('/clock', ['stamp_ns', 'clock.sec', 'clock.nanosec'])
    np.testing.assert_array_equal(ck['stamp_ns'], ns)
    assert ck['clock.sec'].dtype == np.int32 and ck['clock.nanosec'].dtype == np.uint32
    od = bag.read_arrays('/vessel_1/odom', ['stamp_ns', 'pose.pose.position.y', 'pose.covariance', 'twist.covariance', 'child_frame_id'])
    np.testing.assert_array_equal(od['pose.pose.position.y'], 2.0 * np.arange(N))
    assert od['pose.covariance'].shape == (N, 36)
    np.testing.assert_array_equal(od['twist.covariance'][4], 2 * (np.arange(36) + 4.0))
    assert list(od['child_frame_id'][:3]) == ['vessel_0', 'vessel_1', 'vessel_2']

    # exhaustive: every leaf of every flat topic equals rosbags' deserializer
    for topic, (msgtype, _) in msgs.items():
        layout = bag.layout(topic)
        if not layout.flat:
            continue
        arrays = bag.read_arrays(topic, bag.fields(topic))
        for i, (_, _, raw) in enumerate(bag.raw_messages([topic])):
            ref = TS.deserialize_cdr(raw, msgtype)
            for path in bag.fields(topic):
                val: Any = ref
                for part in path.split('.'):
                    val = getattr(val, part)
                np.testing.assert_array_equal(arrays[path][i], val, err_msg=f'{topic} {path} #{i}')


def test_sequences_of_equal_count_decode_in_bulk(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    """A JointState with the same names everywhere: n x 3 columns, bit for bit; ragged ones fall back."""
    from fleet_bag import _cdr

    bag = open_bag(bag_dir)
    layout = bag.layout('/vessel_1/named')
    assert layout.flat
    f, cid = bag._chan['/vessel_1/named'][0]
    start, length = f.data_span(cid)
    fast = _cdr.decode(f.blob, start, length, layout, {'position', 'name', 'velocity'})
    assert fast is not None  # the bulk path, not the per-message fallback
    want = np.array([m.position for m in msgs['/vessel_1/named'][1]])
    assert fast['position'].shape == (N, 3)
    np.testing.assert_array_equal(fast['position'].view(np.uint64), want.view(np.uint64))
    assert fast['name'].tolist() == [['thetahat', 'thetahat_dot', 'kappa']] * N
    assert fast['velocity'].shape == (N, 0)
    f, cid = bag._chan['/vessel_1/ragged'][0]
    start, length = f.data_span(cid)
    assert _cdr.decode(f.blob, start, length, bag.layout('/vessel_1/ragged'), {'position'}) is None
    rag = bag.read_arrays('/vessel_1/ragged', ['position'])['position']
    assert [list(r) for r in rag[:4]] == [[], [1.0], [2.0, 3.0], []]


def test_read_arrays_slow_path_and_errors(bag_dir: Path) -> None:
    bag = open_bag(bag_dir)
    assert not bag.layout('/formation/poses').flat  # has a sequence -> rosbags fallback
    pa = bag.read_arrays('/formation/poses', ['stamp_ns', 'header.frame_id'])
    assert pa['stamp_ns'][1] == BASE + 10_000_000
    assert pa['header.frame_id'][1] == FRAMES[1]
    with pytest.raises(BagContentError, match='/nope') as exc:
        bag.read_arrays('/nope', ['x'])
    assert str(bag_dir) in str(exc.value)
    with pytest.raises(BagContentError, match='not in geometry_msgs/msg/Vector3Stamped'):
        bag.read_arrays('/vessel_1/error', ['w'])
    with pytest.raises(BagContentError):
        list(bag.messages(['/missing']))


def chunked_bag(tmp: Path, msgs: dict[str, tuple[str, list[Any]]], reps: int = 20) -> Path:
    """A bag with many small chunks, messages in strict log-time order."""
    path = tmp / 'chunked'
    with BagWriter(path, metadata=META, attachments={'scenario.yaml': SCENARIO}, chunk_size=4096) as w:
        for topic, (msgtype, _) in msgs.items():
            w.add_topic(topic, msgtype)
        t = BASE
        for _ in range(reps):
            for i in range(N):
                for topic, (_, lst) in msgs.items():
                    w.write(topic, t, cdr(lst[i]))
                    t += 1
    return path


def test_truncated_files(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    from mcap.reader import make_reader

    src = chunked_bag(tmp_path, msgs)
    data = (src / 'chunked_0.mcap').read_bytes()
    full = open_bag(src)
    total = full.message_count
    assert total == 20 * N * len(msgs)
    with (src / 'chunked_0.mcap').open('rb') as fh:
        chunk_idx = make_reader(fh).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunk_idx) > 20
    all_times = np.sort(np.concatenate([full.read_arrays(t, ['log_time_ns'])['log_time_ns'] for t in full.topics]))

    cuts = [
        chunk_idx[3].chunk_start_offset + 100,  # mid chunk 3
        chunk_idx[3].chunk_start_offset,  # right before chunk 3
        chunk_idx[10].chunk_start_offset + chunk_idx[10].chunk_length + 5,  # inside msg indexes of chunk 10
        chunk_idx[-1].chunk_start_offset + chunk_idx[-1].chunk_length,  # after last chunk, no indexes
        len(data) - 20,  # inside footer
        len(data) // 2,
    ]
    for cut in cuts:
        bagdir = tmp_path / f'cut_{cut}'
        bagdir.mkdir()
        (bagdir / 'cut_0.mcap').write_bytes(data[:cut])  # no metadata.yaml, like a killed run
        bag = open_bag(bagdir)
        assert bag.truncated, cut
        assert bag.truncated_at is not None and bag.truncated_at <= cut
        assert bag.files[0].reason
        # complete chunks before the cut are all read; nothing after
        complete = [c for c in chunk_idx if c.chunk_start_offset + c.chunk_length <= cut]
        times = np.sort(np.concatenate([bag.read_arrays(t, ['log_time_ns'])['log_time_ns'] for t in bag.topics]))
        expect_end = max(c.message_end_time for c in complete)
        assert bag.end_time_ns == expect_end
        np.testing.assert_array_equal(times, all_times[all_times <= expect_end])
        assert bag.message_count == len(times)
        assert bag.metadata == META and bag.attachments == {'scenario.yaml': SCENARIO}
        # values are right, not just counts
        vec = bag.read_arrays('/vessel_1/error', ['x'])['x']
        np.testing.assert_array_equal(vec, np.tile(np.arange(N, dtype=float), 20)[: len(vec)])
        n = sum(1 for _ in bag.messages(['/vessel_1/odom']))
        assert n == bag.topics['/vessel_1/odom'].count

    # cut inside the first chunk: the run metadata and attachments (written before it) are
    # there; the schemas and channels are inside the chunk (mcap's writer puts them there, as
    # libmcap does for rosbag2), so no topic and no message
    bag = open_bag_bytes(tmp_path, data[: chunk_idx[0].chunk_start_offset + 10])
    assert bag.truncated and bag.message_count == 0 and not bag.topics
    assert bag.metadata == META and bag.attachments == {'scenario.yaml': SCENARIO}


def open_bag_bytes(tmp: Path, data: bytes) -> Any:
    p = tmp / f'blob_{len(data)}.mcap'
    p.write_bytes(data)
    return open_bag(p)


def test_flush_makes_data_durable_before_close(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    w = BagWriter(tmp_path / 'live', metadata=META, flush_interval_s=None)
    w.open()
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for i in range(10):
        w.write('/clock', BASE + i, cdr(msgs['/clock'][1][i]))
    w.flush()
    w.write('/clock', BASE + 99, cdr(msgs['/clock'][1][0]))  # stays in the open chunk
    bag = open_bag(tmp_path / 'live')  # the writer is still open (no footer, no metadata.yaml)
    assert bag.truncated and bag.topics['/clock'].count == 10
    np.testing.assert_array_equal(bag.read_arrays('/clock', ['log_time_ns'])['log_time_ns'], BASE + np.arange(10))
    w.close()
    bag = open_bag(tmp_path / 'live')
    assert not bag.truncated and bag.topics['/clock'].count == 11


def test_garbage_and_missing(tmp_path: Path) -> None:
    with pytest.raises(BagNotFoundError) as exc:
        open_bag(tmp_path / 'does_not_exist')
    assert 'does_not_exist' in str(exc.value)
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'this is not an mcap file at all' * 100)
    with pytest.raises(BagCorruptError) as exc2:
        open_bag(garbage)
    assert str(garbage) in str(exc2.value) and 'magic' in str(exc2.value)
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    with pytest.raises(BagCorruptError, match='empty'):
        open_bag(empty)
    gdir = tmp_path / 'gdir'
    gdir.mkdir()
    (gdir / 'gdir_0.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\xff' * 64)
    with pytest.raises(BagCorruptError, match='gdir_0.mcap'):
        open_bag(gdir)
    nodir = tmp_path / 'nomcap'
    nodir.mkdir()
    with pytest.raises(BagNotFoundError, match='no .mcap'):
        open_bag(nodir)
    bad_yaml = tmp_path / 'badyaml'
    bad_yaml.mkdir()
    (bad_yaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    with pytest.raises(BagCorruptError, match='metadata.yaml'):
        open_bag(bad_yaml)


def test_corrupted_chunk_crc_stops_there(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    from mcap.reader import make_reader

    src = chunked_bag(tmp_path, msgs, reps=2)
    path = src / 'chunked_0.mcap'
    with path.open('rb') as fh:
        ci = make_reader(fh).get_summary().chunk_indexes  # type: ignore[union-attr]
    data = bytearray(path.read_bytes())
    data[ci[2].chunk_start_offset + ci[2].chunk_length - 3] ^= 0xFF  # flip a byte in chunk 2's data
    path.write_bytes(bytes(data))
    bag = open_bag(src)
    assert bag.truncated and 'CRC' in bag.files[0].reason
    assert bag.end_time_ns == ci[1].message_end_time


def test_corrupted_attachment_crc_stops_there(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    src = chunked_bag(tmp_path, msgs, reps=1)
    path = src / 'chunked_0.mcap'
    data = bytearray(path.read_bytes())
    at = data.index(SCENARIO)
    data[at + 3] ^= 0x01  # one bit of the scenario attachment
    path.write_bytes(bytes(data))
    bag = open_bag(src)
    assert bag.truncated and 'CRC' in bag.files[0].reason and 'scenario.yaml' in bag.files[0].reason
    assert bag.attachments == {} and bag.message_count == 0  # nothing after the damaged record is trusted
    assert open_bag(src, validate_crcs=False).attachments['scenario.yaml'] != SCENARIO  # read, unchecked


def test_writer_errors(tmp_path: Path) -> None:
    from fleet_bag import BagWriteError

    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/a', 'std_msgs/msg/Float64')
        with pytest.raises(BagContentError, match='/b'):
            w.write('/b', 1, b'')
        with pytest.raises(BagContentError, match='not_a/msg/Type'):
            w.add_topic('/c', 'not_a/msg/Type')
        with pytest.raises(BagWriteError, match='already'):
            w.add_topic('/a', 'std_msgs/msg/Float64')
    with pytest.raises(BagWriteError, match='exists'):
        BagWriter(tmp_path / 'b').open()
    with pytest.raises(BagWriteError, match='not open'):
        w.write('/a', 1, b'')
    bag = open_bag(tmp_path / 'b')
    assert bag.message_count == 0 and not bag.truncated


def _foreign_mcap(path: Path, msgs: dict[str, tuple[str, list[Any]]], compression: str) -> int:
    """An MCAP written by the mcap library: schemas/channels inside (compressed) chunks."""
    from mcap.writer import CompressionType, Writer

    from fleet_bag.typesupport import message_definition
    from fleet_bag.writer import qos_yaml_string

    comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}[compression]
    count = 0
    with path.open('wb') as fh:
        w = Writer(fh, chunk_size=2048, compression=comp)
        w.start(profile='ros2', library='test')
        ids = {}
        for topic, (msgtype, _) in msgs.items():
            text, rihs = message_definition(msgtype)
            sid = w.register_schema(msgtype, 'ros2msg', text.encode())
            ids[topic] = w.register_channel(
                topic, 'cdr', sid,
                {'offered_qos_profiles': qos_yaml_string([QOS.get(topic, QosSpec())]), 'topic_type_hash': rihs},
            )
        for i in range(N):
            for j, (topic, (_, lst)) in enumerate(msgs.items()):
                w.add_message(ids[topic], BASE + i * 10_000_000 + j, cdr(lst[i]), BASE + i * 10_000_000)
                count += 1
        w.finish()  # type: ignore[no-untyped-call]
    return count


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_reads_compressed_foreign_mcap(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]], compression: str) -> None:
    path = tmp_path / f'foreign_{compression}.mcap'
    count = _foreign_mcap(path, msgs, compression)
    bag = open_bag(path)
    assert not bag.truncated and bag.message_count == count
    assert bag.topics['/clock'].offered_qos == (QOS['/clock'],)
    a = bag.read_arrays('/vessel_1/wrench', ['stamp_ns', 'force.x'])
    np.testing.assert_array_equal(a['force.x'], 10.0 * np.arange(N))
    # truncated mid-file: channels only known from inside chunks
    data = path.read_bytes()
    cut = open_bag_bytes(tmp_path, data[: len(data) // 2])
    assert cut.truncated and 0 < cut.message_count < count
    b = cut.read_arrays('/vessel_1/wrench', ['force.x'])['force.x']
    np.testing.assert_array_equal(b, 10.0 * np.arange(len(b)))


_KILL_SCRIPT = r'''
import sys, time
sys.path.insert(0, {pkg!r})
from fleet_bag import BagWriter
from fleet_bag.typesupport import jazzy_typestore
ts = jazzy_typestore(); T = ts.types
raw = bytes(ts.serialize_cdr(T['rosgraph_msgs/msg/Clock'](clock=T['builtin_interfaces/msg/Time'](sec=1, nanosec=0)), 'rosgraph_msgs/msg/Clock'))
w = BagWriter({out!r}, metadata={{'scenario': 'killed'}}, attachments={{'scenario.yaml': b'a: 1'}}, chunk_size=4096, flush_interval_s=0.05, chunked={chunked!r})
w.open()
w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
i = 0
while True:
    w.write('/clock', 10**9 + i, raw)
    i += 1
    if i == 20000:
        print('ready', flush=True)
        if not {chunked!r}:
            time.sleep(60)  # unchunked: every message written so far must survive the kill
    if i % 1000 == 0:
        time.sleep(0.001)
'''


@pytest.mark.parametrize('chunked', [True, False], ids=['chunked', 'unchunked'])
def test_sigkilled_writer_leaves_readable_bag(tmp_path: Path, chunked: bool) -> None:
    """Chunked: at most the open chunk is lost. Unchunked (a process's part, fleet_ros.recording): nothing."""
    import os
    import signal
    import subprocess

    out = tmp_path / 'killed'
    proc = subprocess.Popen(
        [sys.executable, '-c', _KILL_SCRIPT.format(pkg=str(_PKG), out=str(out), chunked=chunked)],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == 'ready'
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert not (out / 'metadata.yaml').exists()
    bag = open_bag(out)
    assert bag.truncated
    assert bag.metadata == {'scenario': 'killed'} and bag.attachments == {'scenario.yaml': b'a: 1'}
    n = bag.topics['/clock'].count
    if chunked:
        assert n >= 19000  # at most one 4 KiB chunk (~90 messages) / 50 ms lost
    else:
        assert n == 20000  # every message written before the kill
    t = bag.read_arrays('/clock', ['log_time_ns', 'stamp_ns'])
    np.testing.assert_array_equal(t['log_time_ns'], 10**9 + np.arange(n))
    assert np.all(t['stamp_ns'] == 10**9)


def test_unchunked_records_are_the_mcap_librarys_own(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    """Unchunked (a process's part) the Message records are packed by BagWriter itself; the file is, byte for
    byte, the one the mcap library's add_message writes (records, summary, statistics), a topic added between
    messages and a second metadata record included, and it reads back whole."""
    def write(path: Path, direct: bool) -> bytes:
        path.parent.mkdir()
        w = BagWriter(path, metadata=META, chunked=False)
        w._direct = direct
        w.open()
        topics = list(msgs.items())
        for topic, (msgtype, _) in topics[:-1]:
            w.add_topic(topic, msgtype, QOS.get(topic, QosSpec()))
        for i in range(N):
            if i == N // 2:
                w.add_topic(topics[-1][0], topics[-1][1][0])
            for j, (topic, (_, lst)) in enumerate(topics if i >= N // 2 else topics[:-1]):
                # log times out of order within a step, as parts of several publishers see them
                w.write(topic, BASE + i * 10_000_000 - j, cdr(lst[i]), publish_time_ns=BASE + i)
        w.set_metadata({'recording_report': '{}'})
        w.close()
        return (path / f'{path.name}_0.mcap').read_bytes()

    # (one bag name: metadata.yaml and the rosbag2 record name the file)
    assert write(tmp_path / 'direct' / 'part', True) == write(tmp_path / 'library' / 'part', False)
    bag = open_bag(tmp_path / 'direct' / 'part')
    assert not bag.truncated
    assert {t: bag.topics[t].count for t in msgs} == {t: N if t != list(msgs)[-1] else N - N // 2 for t in msgs}


def test_sequence_per_channel_and_one_rosbag2_record(bag_dir: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    """As rosbag2 does: each channel counts its messages 1, 2, ...; one ``rosbag2`` record."""
    from mcap.reader import make_reader

    with (bag_dir / 'run_001_0.mcap').open('rb') as fh:
        reader = make_reader(fh)
        seqs: dict[str, list[int]] = {}
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            seqs.setdefault(ch.topic, []).append(msg.sequence)
        names = [m.name for m in reader.iter_metadata()]
    assert set(seqs) == set(msgs)
    for topic, seq in seqs.items():
        assert seq == list(range(1, N + 1)), topic
    assert names.count('rosbag2') == 1 and names.count('fleet_bag') == 1


def test_flush_if_due(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    w = BagWriter(tmp_path / 'due', flush_interval_s=3600.0)
    w.open()
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    w.write('/clock', BASE, cdr(msgs['/clock'][1][0]))
    assert not w.flush_if_due()  # not due: the message stays in the open chunk
    assert open_bag(tmp_path / 'due').message_count == 0
    w._flush_interval = 0.0  # due at once
    assert w.flush_if_due()
    assert open_bag(tmp_path / 'due').message_count == 1
    w.close()
    assert not w.flush_if_due()  # closed: nothing to do


def test_merge_round_trip_in_log_time_order(tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]]) -> None:
    """Parts written by several processes (each its own topics, one topic in two parts as after a restart) merge
    into one bag: every message once, bytes unchanged, log-time order, ties in the parts' order; a truncated part
    contributes what it holds."""
    from fleet_bag import merge_bags

    topics = list(msgs)
    split = {0: topics[: len(topics) // 2], 1: topics[len(topics) // 2:]}
    parts = []
    for p, names in split.items():
        with BagWriter(tmp_path / f'part{p}', chunk_size=1024) as w:  # small chunks: a cut keeps some
            for topic in names:
                w.add_topic(topic, msgs[topic][0], QOS.get(topic, QosSpec()))
            for i in range(N):
                for topic in names:  # equal log times in both parts: part 0's go first
                    w.write(topic, BASE + i * 10_000_000, cdr(msgs[topic][1][i]))
        parts.append(tmp_path / f'part{p}')
    # a restarted process: the second half of topics[0]'s messages in a third part
    restarted = topics[0]
    with BagWriter(tmp_path / 'part2') as w:
        w.add_topic(restarted, msgs[restarted][0])
        for i in range(N):
            w.write(restarted, BASE + i * 10_000_000 + 5, cdr(msgs[restarted][1][i]))
    parts.append(tmp_path / 'part2')
    summary = merge_bags(parts, tmp_path / 'merged', metadata={'k': 'v'}, attachments={'a.txt': b'x'})
    assert [s.messages for s in summary] == [N * len(split[0]), N * len(split[1]), N]
    assert not any(s.truncated for s in summary)
    bag = open_bag(tmp_path / 'merged')
    assert bag.metadata['k'] == 'v' and bag.attachments['a.txt'] == b'x'
    assert set(bag.topics) == set(topics)
    assert bag.topics[restarted].count == 2 * N
    got = list(bag.raw_messages())
    times = [t for _, t, _ in got]
    assert times == sorted(times)
    first = [topic for topic, t, _ in got if t == BASE]
    assert first == split[0] + split[1]
    for topic in topics:
        want = [cdr(m) for m in msgs[topic][1]]
        have = [d for tp, _, d in got if tp == topic]
        assert (have[::2] if topic == restarted else have) == want
    assert bag.topics[topics[0]].offered_qos == tuple(open_bag(parts[0]).topics[topics[0]].offered_qos) + tuple(
        q for q in open_bag(parts[2]).topics[topics[0]].offered_qos
        if q not in open_bag(parts[0]).topics[topics[0]].offered_qos)
    # a part cut mid-run (its process killed): what it holds is merged, and the summary says it was cut
    data = (parts[1] / 'part1_0.mcap').read_bytes()
    (parts[1] / 'metadata.yaml').unlink()
    (parts[1] / 'part1_0.mcap').write_bytes(data[: len(data) // 2])
    cut = merge_bags(parts, tmp_path / 'merged_cut')
    assert cut[1].truncated and 0 < cut[1].messages < N * len(split[1])
    assert cut[1].end_ns is not None and cut[1].end_ns < BASE + (N - 1) * 10_000_000
    with pytest.raises(BagError):
        merge_bags(parts, tmp_path / 'merged_cut')  # exists: nothing overwritten


def test_collect_parts_of_several_hosts_names_a_missing_and_a_cut_host(tmp_path: Path) -> None:
    """Parts in several copies of a run directory (one per host) collected into one bag; a host no copy holds is
    missing, a host without its manifest is cut; a bag not collected from parts is never replaced."""
    import yaml

    import shutil

    from fleet_bag import collect_parts
    from fleet_bag.errors import BagError

    String = T['std_msgs/msg/String']

    run = tmp_path / 'run'
    run.mkdir()
    (run / 'scenario.yaml').write_text('name: x\n')
    (run / 'hosts.yaml').write_text(yaml.safe_dump({'hosts': {'a': ['/x'], 'b': ['/y'], 'c': ['/z']}}))
    (run / 'bag_metadata.yaml').write_text(yaml.safe_dump({'metadata': {'scenario': 'x'},
                                                           'attachments': ['scenario.yaml']}))
    copies = {}
    for host, finished in (('a', True), ('b', False)):
        part = tmp_path / f'copy_{host}' / 'parts' / host / 'proc'
        with BagWriter(part) as w:
            w.add_topic(f'/{host}', 'std_msgs/msg/String')
            for i in range(3):
                w.write(f'/{host}', BASE + i, cdr(String(data=f'{host}{i}')))
        if finished:
            (part.parent / 'host.yaml').write_text(yaml.safe_dump({'host': host, 'status': 0}))
        copies[host] = part.parents[2]
    col = collect_parts(run, [copies['a'], copies['b']])
    assert col.missing == ('c',) and set(col.cut) == {'b'} and not col.complete
    assert any('host c: missing' in line for line in col.lines())
    bag = open_bag(run / 'bag')
    assert bag.topics['/a'].count == 3 and bag.topics['/b'].count == 3
    assert bag.attachments['scenario.yaml'] == b'name: x\n' and bag.metadata['scenario'] == 'x'
    col = collect_parts(run, [copies['a']])  # a collected bag is replaced by the next collection
    assert col.missing == ('b', 'c') and '/b' not in open_bag(run / 'bag').topics
    (tmp_path / 'other').mkdir()
    with BagWriter(tmp_path / 'other' / 'bag') as w:
        w.add_topic('/a', 'std_msgs/msg/String')
    shutil.copy(run / 'hosts.yaml', tmp_path / 'other')
    shutil.copy(run / 'bag_metadata.yaml', tmp_path / 'other')
    with pytest.raises(BagError, match='was not collected'):
        collect_parts(tmp_path / 'other', [copies['a']])


def test_unchunked_held_records_reach_the_os_together_at_release(tmp_path: Path,
                                                                 msgs: dict[str, tuple[str, list[Any]]]) -> None:
    """hold() keeps an unchunked writer's records in the file buffer (one write call at release or write_held,
    nested holds at the outermost release); unheld, each record is on disk as it is written."""
    w = BagWriter(tmp_path / 'held', chunked=False)
    w.open()
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    mcap = tmp_path / 'held' / 'held_0.mcap'
    data = cdr(msgs['/clock'][1][0])
    size = mcap.stat().st_size
    w.write('/clock', BASE, data)
    assert mcap.stat().st_size > size  # unheld: to the OS at once
    size = mcap.stat().st_size
    w.hold()
    w.hold()
    w.write('/clock', BASE + 1, data)
    w.write('/clock', BASE + 2, data)
    assert mcap.stat().st_size == size  # held: nothing written yet
    w.release()
    assert mcap.stat().st_size == size  # an inner release writes nothing
    w.write_held()  # (before a recorded message leaves the process)
    assert mcap.stat().st_size > size
    size = mcap.stat().st_size
    w.write('/clock', BASE + 3, data)
    assert mcap.stat().st_size == size
    w.release()
    assert mcap.stat().st_size > size
    w.close()
    bag = open_bag(tmp_path / 'held')
    np.testing.assert_array_equal(bag.read_arrays('/clock', ['log_time_ns'])['log_time_ns'], BASE + np.arange(4))


def test_background_sync_never_makes_the_writer_wait_for_the_disk(
        tmp_path: Path, msgs: dict[str, tuple[str, list[Any]]], monkeypatch: pytest.MonkeyPatch) -> None:
    """With background_sync a flush hands the bytes to the OS and returns while the fsync is still under way
    (here held until the test lets it go: no timing involved); close syncs in the caller; a failed background
    fsync is raised by the next flush and by close, with the file still finished."""
    import os
    import threading

    import fleet_bag.writer as writer_module

    entered, proceed = threading.Event(), threading.Event()
    synced: list[int] = []
    real_fsync = os.fsync

    def slow_fsync(fd: int) -> None:  # a disk busy with another process's writes
        if threading.current_thread() is not threading.main_thread():
            entered.set()
            assert proceed.wait(60), 'the test never released the background fsync'
        synced.append(fd)
        real_fsync(fd)

    monkeypatch.setattr(writer_module.os, 'fsync', slow_fsync)
    w = BagWriter(tmp_path / 'bg', metadata=META, flush_interval_s=None, chunked=False, background_sync=True)
    w.open()
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for i in range(5):
        w.write('/clock', BASE + i, cdr(msgs['/clock'][1][i]))
    w.flush()  # returns although the fsync it asked for is blocked
    assert entered.wait(60), 'no background fsync was started'
    assert open_bag(tmp_path / 'bg').topics['/clock'].count == 5  # with the OS already: readable
    w.write('/clock', BASE + 5, cdr(msgs['/clock'][1][5]))
    w.flush()  # while the first is still blocked: served by one more fsync later
    proceed.set()
    w.close()
    assert len(synced) >= 2  # the background one(s) and close's own, in this thread
    bag = open_bag(tmp_path / 'bg')
    assert not bag.truncated and bag.topics['/clock'].count == 6

    failed = threading.Event()

    def failing_fsync(fd: int) -> None:
        failed.set()
        raise OSError(5, 'Input/output error')

    monkeypatch.setattr(writer_module.os, 'fsync', failing_fsync)
    w = BagWriter(tmp_path / 'eio', flush_interval_s=None, chunked=False, background_sync=True, fsync=True)
    with pytest.raises(BagWriteError, match='Input/output error'):
        w.open()  # open's own first sync runs in the caller
    monkeypatch.setattr(writer_module.os, 'fsync', real_fsync)
    w = BagWriter(tmp_path / 'eio2', flush_interval_s=None, chunked=False, background_sync=True)
    w.open()
    monkeypatch.setattr(writer_module.os, 'fsync', failing_fsync)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    w.write('/clock', BASE, cdr(msgs['/clock'][1][0]))
    w.flush()  # the failure happens in the thread ...
    assert w._syncer is not None and failed.wait(60)
    w._syncer._thread.join(60)  # a failed background fsync ends its thread, the error kept
    assert w._syncer.error is not None
    with pytest.raises(BagWriteError, match='fsync failed'):
        w.flush()  # ... and is raised here
    monkeypatch.setattr(writer_module.os, 'fsync', real_fsync)
    with pytest.raises(BagWriteError, match='fsync failed'):
        w.close()
    assert open_bag(tmp_path / 'eio2').topics['/clock'].count == 1  # finished all the same
