"""ingest.bags reads and writes session bags without ROS, and refuses bad bags with one line."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import pathlib
import shutil

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
import yaml

from magcal_node.ingest import bags as bag_io
from magcal_node.calibration import fit
from magcal_node.ingest import load_samples
from magcal_node.cli import main
from magcal_node.ingest.messages import field_command_event, stamp_to_seconds
from magcal_node.ros.conversions import vector3_to_array
from magcal_node.ingest.accumulator import StepAccumulator

REPO = pathlib.Path(__file__).resolve().parents[4]


def _make_bags():
    spec = importlib.util.spec_from_file_location('make_bags', REPO / 'bags' / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_bags = _make_bags()


@pytest.fixture(scope='module')
def typestore():
    return bag_io.magcal_typestore()


@pytest.fixture(scope='module')
def session_bag(tmp_path_factory) -> tuple[pathlib.Path, dict]:
    path = tmp_path_factory.mktemp('bags') / 'session'
    return path, make_bags.write_synthetic_session(path, steps=24, noise=1e-9, rng_seed=4)


def _tree_digest(path: pathlib.Path) -> dict:
    """Return {file: (size, mtime_ns, sha256)} of every file under (or at) ``path``."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob('*') if p.is_file())
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns,
                     hashlib.sha256(p.read_bytes()).hexdigest()) for p in files}


def _magnetic_message(typestore, sec, nanosec, frame_id, xyz):
    types = typestore.types
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id)
    return types[bag_io.MAGNETIC_FIELD](
        header=header, magnetic_field=types['geometry_msgs/msg/Vector3'](
            x=xyz[0], y=xyz[1], z=xyz[2]), magnetic_field_covariance=np.arange(9.0))


class TestFastDecoder:
    def test_numpy_view_equals_the_rosbags_deserializer(self, typestore):
        rng = np.random.default_rng(1)
        frames = ['', 'a', 'abc', 'abcd', 'abcdefg', 'magnetometer', 'sensor/frame_0123456']
        msgs, raws = [], []
        for i in range(300):
            msg = _magnetic_message(typestore, int(rng.integers(0, 2**31 - 1)),
                                    int(rng.integers(0, 10**9)), frames[i % len(frames)],
                                    rng.standard_normal(3) * 1e-5)
            msgs.append(msg)
            # Every fifth message big-endian: the fast path must hand it to the reference.
            raws.append(bytes(typestore.serialize_cdr(msg, bag_io.MAGNETIC_FIELD,
                                                      little_endian=i % 5 != 0)))
        sec, nanosec, field, frame_ids = bag_io.decode_magnetic_field(raws, typestore)
        assert_array_equal(sec, [m.header.stamp.sec for m in msgs])
        assert_array_equal(nanosec, [m.header.stamp.nanosec for m in msgs])
        assert_array_equal(field, [vector3_to_array(m.magnetic_field) for m in msgs])
        assert list(frame_ids) == [m.header.frame_id for m in msgs]

    def test_temperatures_decode_as_the_rosbags_deserializer_does(self, typestore):
        types = typestore.types

        def header(i):
            return types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=i, nanosec=7 * i),
                frame_id='t' * (i % 9))

        msgs = [types[bag_io.TEMPERATURE](header=header(i), temperature=20.0 + i / 7,
                                          variance=i * 1e-3) for i in range(50)]
        raws = [bytes(typestore.serialize_cdr(m, bag_io.TEMPERATURE, little_endian=i % 4 != 0))
                for i, m in enumerate(msgs)]
        for ref, got in zip(msgs, bag_io.decode_temperatures(raws, typestore)):
            assert stamp_to_seconds(got.header.stamp) == stamp_to_seconds(ref.header.stamp)
            assert (got.temperature, got.variance, got.header.frame_id) == (
                ref.temperature, ref.variance, ref.header.frame_id)

    def test_stamps_in_seconds_are_the_nodes_to_the_last_bit(self, session_bag, typestore):
        path, _ = session_bag
        recording = bag_io.read_recording(path)
        from rosbags.rosbag2 import Reader
        with Reader(path) as reader:
            reference = [typestore.deserialize_cdr(d, c.msgtype).header.stamp
                         for c, _, d in reader.messages() if c.msgtype == bag_io.MAGNETIC_FIELD]
        assert recording.readings.stamp_s.tolist() == [stamp_to_seconds(s) for s in reference]


class TestOfflineFit:
    def test_bag_fit_goes_through_the_nodes_accumulator_message_by_message(
            self, session_bag, typestore):
        """load_samples(bag) equals feeding rosbags-deserialized messages as the node does."""
        path, _ = session_bag
        from rosbags.rosbag2 import Reader
        events = []
        with Reader(path) as reader:
            for order, (conn, _, data) in enumerate(reader.messages()):
                msg = typestore.deserialize_cdr(data, conn.msgtype)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                events.append((stamp, order, conn.topic, msg))
        acc = StepAccumulator()
        for _, _, topic, msg in sorted(events, key=lambda e: (e[0], e[1])):
            if topic == '/field_command':
                acc.add_command(field_command_event(msg))
            elif topic == '/magnetic_field':
                if not acc.frame_id and msg.header.frame_id:
                    acc.frame_id = msg.header.frame_id
                acc.add_reading(stamp_to_seconds(msg.header.stamp),
                                vector3_to_array(msg.magnetic_field), msg.header.frame_id)
            else:
                acc.add_temperature(topic.rsplit('/', 1)[-1],
                                    stamp_to_seconds(msg.header.stamp), msg.temperature)
        expected = acc.to_calibration_data()
        data = load_samples(path)
        assert data.n_samples == 24
        assert_array_equal(data.raw, expected.raw)
        assert_array_equal(data.reference_vector, expected.reference_vector)
        assert_array_equal(data.raw_std, expected.raw_std)
        assert_array_equal(data.temperature_sensor, expected.temperature_sensor)

    def test_a_bag_with_a_scalar_reference_fits_against_the_scalar(self, tmp_path):
        path = tmp_path / 'scalar_session'
        truth = make_bags.write_synthetic_session(path, steps=30, noise=1e-9, rng_seed=6,
                                                  scalar_rate=4.0)
        recording = bag_io.read_recording(path)
        assert recording.reference == 'scalar' and len(recording.scalars) > 0
        data = load_samples(path)
        assert data.reference_vector is None
        assert_allclose(data.reference_scalar, 50e-6, rtol=0, atol=1e-15)
        result = fit(data, model='linear12', method='auto', robust=True)
        assert result.success and result.method == 'scalar'
        # A scalar fit fixes the offset and |M (raw - b)|, not the rotation of M.
        sigma = dict(zip(result.parameter_names, result.std))
        for axis, value, true in zip('xyz', result.offset, truth['offset']):
            assert abs(value - true) < 4 * sigma[f'b_{axis}'], axis
        modulus = np.linalg.norm((data.raw - result.offset) @ result.matrix.T, axis=1)
        assert_allclose(modulus, 50e-6, rtol=1e-4)

    def test_fit_of_a_synthetic_bag_finds_its_truth_within_4_sigma(self, session_bag):
        path, truth = session_bag
        result = fit(load_samples(path), model='linear12', method='auto', robust=True)
        assert result.success
        std = dict(zip(result.parameter_names, result.std))
        names = [f'M_{r}{c}' for r in 'xyz' for c in 'xyz']
        for name, value, true in zip(names, np.ravel(result.matrix), np.ravel(truth['matrix'])):
            assert abs(value - true) < 4 * std[name], name
        for axis, value, true in zip('xyz', result.offset, truth['offset']):
            assert abs(value - true) < 4 * std[f'b_{axis}'], axis

    def test_a_bag_fit_carries_the_frame_of_the_coils_commands(self, session_bag):
        """The synthetic bag and the recorded session stamp FieldCommand with 'coil'."""
        for path in (session_bag[0], REPO / 'bags' / 'helmholtz_default'):
            result = fit(load_samples(path), model='linear12', method='vector', robust=True)
            assert result.success and result.reference_frame_id == 'coil', path

    def test_sqlite3_and_mcap_bags_of_one_session_fit_alike(self, tmp_path):
        mcap, db3 = tmp_path / 'a', tmp_path / 'b'
        make_bags.write_synthetic_session(mcap, steps=12, rng_seed=2)
        make_bags.write_synthetic_session(db3, steps=12, rng_seed=2, storage='sqlite3')
        assert (db3 / 'b.db3').is_file()
        a, b = load_samples(mcap), load_samples(db3)
        assert_array_equal(a.raw, b.raw)
        # A bare storage file (no metadata.yaml) is a bag too.
        assert_array_equal(load_samples(db3 / 'b.db3').raw, a.raw)
        assert_array_equal(load_samples(mcap / 'a.mcap').raw, a.raw)


class TestWriter:
    def test_bag_is_metadata_version_9_with_embedded_definitions(self, session_bag):
        path, _ = session_bag
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert info['version'] == 9
        assert info['storage_identifier'] == 'mcap'
        from mcap.reader import make_reader
        with open(path / 'session.mcap', 'rb') as handle:
            reader = make_reader(handle)
            schemas = {s.name: s for s in reader.get_summary().schemas.values()}
        command = schemas['magcal_msgs/msg/FieldCommand']
        assert command.encoding == 'ros2msg'
        assert b'uint32 sequence_id' in command.data and b'MSG: std_msgs/Header' in command.data

    def test_a_reader_without_magcal_msgs_decodes_the_bag(self, session_bag):
        """The bag's own definitions suffice: an empty typestore plus what the bag carries."""
        from rosbags.highlevel import AnyReader
        path, _ = session_bag
        with AnyReader([path]) as reader:
            assert 'magcal_msgs/msg/FieldCommand' in reader.typestore.fielddefs
            conn = next(c for c in reader.connections if c.topic == '/field_command')
            first = next(reader.messages(connections=[conn]))
            msg = reader.deserialize(first[2], conn.msgtype)
        assert msg.step_count == 24 and msg.sequence_id == 7

    def test_an_unclosed_bag_never_appears_under_its_name(self, tmp_path):
        writer = bag_io.BagWriter(tmp_path / 'bag')
        writer.add_topic('/magnetic_field', bag_io.MAGNETIC_FIELD)
        writer.write('/magnetic_field', 1, b'\x00\x01\x00\x00')
        assert not (tmp_path / 'bag').exists()
        assert [p.name.startswith('.bag.partial-') for p in tmp_path.iterdir()] == [True]
        writer.abort()
        assert list(tmp_path.iterdir()) == []

    def test_close_renames_and_an_existing_bag_is_never_overwritten(self, tmp_path):
        with bag_io.BagWriter(tmp_path / 'bag') as writer:
            writer.add_topic('/field_command', bag_io.FIELD_COMMAND)
        names = sorted(p.name for p in (tmp_path / 'bag').iterdir())
        assert names == ['bag.mcap', 'metadata.yaml']
        assert [p.name for p in tmp_path.iterdir()] == ['bag']
        with pytest.raises(bag_io.BagError, match='exists already'):
            bag_io.BagWriter(tmp_path / 'bag')


class TestTopics:
    def test_several_magnetometers_need_a_choice_and_the_error_lists_them(self, tmp_path):
        path = tmp_path / 'two'
        make_bags.write_synthetic_session(path, steps=8,
                                          magnetic_topics=('/imu/mag', '/fluxgate/mag'))
        with pytest.raises(bag_io.TopicError) as err:
            bag_io.read_recording(path)
        assert '/fluxgate/mag, /imu/mag' in str(err.value) and '--topic' in str(err.value)
        assert len(bag_io.read_recording(path, '/imu/mag').readings) > 0
        with pytest.raises(bag_io.TopicError, match='no topic /nope.*MagneticField topics: '
                                                    '/fluxgate/mag, /imu/mag'):
            bag_io.read_recording(path, '/nope')


def _corrupt_cases(tmp_path: pathlib.Path, typestore) -> dict[str, tuple[pathlib.Path, str]]:
    """Return {case: (path, words the one-line error must contain)}."""
    cases = {}
    good = tmp_path / 'good'
    make_bags.write_synthetic_session(good, steps=8)
    truncated = tmp_path / 'truncated'
    shutil.copytree(good, truncated)
    storage = truncated / 'good.mcap'
    storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 2])
    cases['truncated'] = (truncated, 'truncated or corrupted')
    corrupted = tmp_path / 'corrupted.mcap'
    data = bytearray((good / 'good.mcap').read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4096] = os.urandom(4096)
    corrupted.write_bytes(bytes(data))
    cases['corrupted'] = (corrupted, 'truncated or corrupted')
    empty = tmp_path / 'empty'
    with bag_io.BagWriter(empty) as writer:
        writer.add_topic('/magnetic_field', bag_io.MAGNETIC_FIELD)
    cases['empty'] = (empty, 'empty')
    no_mag = tmp_path / 'no_mag'
    with bag_io.BagWriter(no_mag) as writer:
        writer.add_topic('/field_command', bag_io.FIELD_COMMAND)
        writer.write('/field_command', 5, bytes(typestore.serialize_cdr(
            typestore.types[bag_io.FIELD_COMMAND](
                header=typestore.types['std_msgs/msg/Header'](
                    stamp=typestore.types['builtin_interfaces/msg/Time'](sec=1, nanosec=0),
                    frame_id='coil'),
                step_index=0, step_count=1,
                field=typestore.types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0),
                settled=True, sequence_id=1), bag_io.FIELD_COMMAND)))
    cases['no MagneticField'] = (no_mag, 'no sensor_msgs/msg/MagneticField topic')
    undefined = tmp_path / 'undefined'
    _write_without_custom_definitions(good, undefined)
    cases['missing definitions'] = (undefined, 'magcal_msgs/msg/FieldCommand')
    text = tmp_path / 'notes.mcap'
    text.write_text('not a bag\n')
    cases['text named .mcap'] = (text, 'not an MCAP file')
    directory = tmp_path / 'plain_dir'
    directory.mkdir()
    (directory / 'data.txt').write_text('1,2,3\n')
    cases['directory'] = (directory, 'directory')
    zero = tmp_path / 'zero.db3'
    zero.write_bytes(b'')
    cases['zero-byte db3'] = (zero, 'empty')
    return cases


def _write_without_custom_definitions(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Copy a bag with plain rosbags calls, leaving the magcal_msgs definitions out."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    with Reader(src) as reader, Writer(dst, version=9,
                                       storage_plugin=StoragePlugin.SQLITE3) as writer:
        new = {}
        for conn in reader.connections:
            custom = conn.msgtype.startswith('magcal_msgs/')
            new[conn.id] = writer.add_connection(
                conn.topic, conn.msgtype, msgdef='' if custom else conn.msgdef.data,
                rihs01=conn.digest)
        for conn, log_ns, data in reader.messages():
            writer.write(new[conn.id], log_ns, data)


def test_bad_bags_get_one_line_errors_and_stay_untouched(tmp_path, typestore, capsys):
    cases = _corrupt_cases(tmp_path, typestore)
    cases['missing path'] = (tmp_path / 'nowhere.mcap', 'no such bag')
    for name, (path, words) in cases.items():
        before = _tree_digest(path) if path.exists() else None
        code = main(['fit', str(path)])
        err = capsys.readouterr().err
        assert code == 1, (name, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('magcal fit: error: '), (name, err)
        assert 'Traceback' not in err and 'internal error' not in err, (name, err)
        assert words in lines[0], (name, lines[0])
        assert (_tree_digest(path) if path.exists() else None) == before, name
