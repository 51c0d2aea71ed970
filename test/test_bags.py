"""Recorded sessions end to end: the shipped bags, record, replay over DDS and offline fit.

Live session, replay and offline fit of the same data must give the same coefficients (to
1e-9 relative): all three reduce the readings with the node's StepAccumulator in stamp order.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import re
import tempfile

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

from magcal_node.ingest import bags as bag_io
from magcal_node.calibration import fit
from magcal_node.ingest import load_samples
from magcal_node.cli import main
from magcal_node.ros.conversions import calibration_from_msg

REPO = pathlib.Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
#: Sessions against the coil's commanded vectors, and the Ørsted session against the scalar.
VECTOR_BAGS = ('helmholtz_default', 'outliers_drift')
SCALAR_BAG = 'orsted_scalar'
SHIPPED = VECTOR_BAGS + (SCALAR_BAG,)

#: Agreement asked of live, replay and offline coefficients (relative to the largest entry).
SAME = 1e-9


def _relative(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _fit(path) -> object:
    """Fit a bag as its session did: linear12 against the coil, orsted against the scalar."""
    data = load_samples(path)
    if data.reference_scalar is not None:
        return fit(data, model='orsted', method='orsted', robust=True)
    return fit(data, model='linear12', method='auto', robust=True)


def _replay_counts(err: str) -> tuple[str, str]:
    """Return the (node, bag) counts of replay's summary line."""
    found = re.search(r'node: ([^;]+); bag: (.+)$', err, re.MULTILINE)
    assert found, err
    return found.group(1), found.group(2)


def _last_status(bag: pathlib.Path):
    """Return the last magcal_msgs/CalibrationStatus recorded in ``bag``.

    Decoded with the definition embedded in the bag (AnyReader), which may be older than
    the workspace's: a bag must stay readable after the message gains fields.
    """
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections
                       if c.msgtype == bag_io.CALIBRATION_STATUS]
        statuses = [reader.deserialize(data, conn.msgtype)
                    for conn, _, data in reader.messages(connections=connections)]
    return statuses[-1]


@pytest.fixture(scope='module')
def info() -> dict:
    return {name: json.loads((BAGS / f'{name}.json').read_text()) for name in SHIPPED}


class TestShippedBags:
    def test_they_are_small_version_9_and_open_with_mcap_and_rosbags(self):
        from mcap.reader import make_reader
        from rosbags.rosbag2 import Reader

        total = 0
        for name in SHIPPED:
            path = BAGS / name
            total += sum(p.stat().st_size for p in path.iterdir())
            meta = yaml.safe_load((path / 'metadata.yaml').read_text())
            meta = meta['rosbag2_bagfile_information']
            assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
            with open(path / f'{name}.mcap', 'rb') as handle:
                count = sum(1 for _ in make_reader(handle).iter_messages())
            assert count == meta['message_count'] > 0
            with Reader(path) as reader:
                assert sum(1 for _ in reader.messages()) == count
        assert total < 5_000_000

    def test_the_session_each_was_recorded_with_is_a_command_of_the_cli(self, info):
        """The recorded command line runs again as it stands: its options are today's."""
        from magcal_node.cli import build_parser

        parser = build_parser()
        for name in SHIPPED:
            args = parser.parse_args(info[name]['session'].split())
            assert args.command == 'session' and args.record == pathlib.Path(name), name
            assert args.rng_seed > 0, name

    def test_each_coil_session_fits_its_truth_within_4_sigma(self, info):
        # The truth is the noise-free session (bags/make_bags.py expected_fit): the same coil
        # residual field, drift and random walk, the sensor's non-linearity, no sensor noise.
        for name in VECTOR_BAGS:
            truth = info[name]['truth']
            result = _fit(BAGS / name)
            assert result.success, name
            expected = np.concatenate([np.ravel(truth['matrix']), truth['offset_T']])
            error = result.parameters - expected
            assert np.all(np.abs(error) <= 4.0 * result.std), (name, dict(
                zip(result.parameter_names, error / result.std)))

    def test_the_injected_spikes_are_rejected_as_outliers(self, info):
        spikes = info['outliers_drift']['spikes_injected']
        assert spikes > 20
        acc = bag_io.recording_accumulator(bag_io.read_recording(BAGS / 'outliers_drift'))
        assert acc.counts.outliers >= spikes

    def test_the_orsted_session_fits_its_24_parameters_within_4_sigma(self, info):
        truth = info[SCALAR_BAG]['truth']
        result = _fit(BAGS / SCALAR_BAG)
        live = info[SCALAR_BAG]['live_result']
        assert result.success
        assert (result.model, result.method) == (live['model'], live['method'])
        assert result.reference_time == truth['reference_time_s']
        assert list(result.parameter_names) == list(truth['parameters'])
        error = result.parameters - np.array(list(truth['parameters'].values()))
        assert np.all(np.abs(error) <= 4.0 * result.std), dict(
            zip(result.parameter_names, error / result.std))
        # The bound counts the reference's stated noise (0.1 nT, two readings per step),
        # which is most of a step's noise here: the sigma must sit near it, not 4x above.
        ratio = result.std / result.crlb_std
        assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio

    @pytest.mark.parametrize('name', ['helmholtz_default', SCALAR_BAG])
    def test_offline_fit_equals_the_live_calibration_recorded_in_the_bag(self, name):
        recording = bag_io.read_recording(BAGS / name)
        assert len(recording.calibrations) == 1
        # The live node reduced exactly what the bag holds (its last recorded status).
        acc = bag_io.recording_accumulator(recording)
        last = _last_status(BAGS / name)
        assert (last.steps_seen, last.samples, last.samples_rejected) == (
            acc.steps_seen, acc.counts.used, acc.counts.rejected)
        live = calibration_from_msg(recording.calibrations[0].msg)
        result = _fit(BAGS / name)
        assert result.model == live.model
        # Equal to SAME of each value, and of each sigma for a value near zero (a drift term
        # of 0.01 sigma moves by 1e-8 of itself when the linear algebra's rounding changes).
        assert np.all(np.abs(result.parameters - live.parameters)
                      <= SAME * (np.abs(live.parameters) + result.std)), (
            dict(zip(result.parameter_names, (result.parameters - live.parameters)
                     / result.std)))


def _lossless_replay(capsys, *args) -> dict:
    """Run ``magcal replay ARGS --json``; check it lost nothing; return its JSON result."""
    code = main(['replay', *args, '--json'])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    node, expected = _replay_counts(captured.err)
    # The zero-loss proof: the node took exactly the steps, samples, rejections,
    # temperatures and scalar readings the bag holds (a lost or late message changes one).
    assert node == expected
    return json.loads(captured.out)


@pytest.mark.ros
def test_replay_at_rate_0_loses_nothing_and_equals_offline_and_live(capsys):
    bag = BAGS / 'helmholtz_default'
    replayed = _lossless_replay(capsys, str(bag), '--namespace', 'replay0')
    offline = _fit(bag)
    live = calibration_from_msg(bag_io.read_recording(bag).calibrations[0].msg)
    for result in (offline, live):
        assert _relative(replayed['matrix'], result.matrix) < SAME
        assert _relative(replayed['offset_T'], result.offset) < SAME


@pytest.mark.ros
def test_replay_of_the_orsted_bag_plays_the_scalar_reference_and_equals_offline(capsys):
    bag = BAGS / SCALAR_BAG
    replayed = _lossless_replay(capsys, str(bag), '--model', 'orsted', '--method', 'orsted',
                                '--namespace', 'replay_orsted')
    offline = _fit(bag)
    assert replayed['model'] == 'orsted' and replayed['n_samples'] == offline.n_samples
    names = list(offline.parameter_names)
    assert_allclose([replayed['parameters'][n] for n in names], offline.parameters, rtol=SAME,
                    atol=0)


def _write_plain_rosbags_session(path: pathlib.Path, steps: int = 12) -> None:
    """Write a session with plain rosbags calls (its own typestore and Writer, sqlite3)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    msg_dir = REPO / 'src' / 'magcal_msgs' / 'msg'
    store.register(get_types_from_msg((msg_dir / 'FieldCommand.msg').read_text(),
                                      'magcal_msgs/msg/FieldCommand'))
    T = store.types
    rng = np.random.default_rng(11)
    gain = np.array([[0.99, 0.01, 0.0], [0.0, 1.01, -0.02], [0.0, 0.0, 1.005]])
    fields = 40e-6 * np.linalg.qr(rng.standard_normal((3, 3)))[0]
    fields = np.vstack([fields, -fields, 40e-6 * rng.standard_normal((steps - 6, 3)) / 1.7])

    def header(ns: int, frame: str):
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame)

    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        cmd = writer.add_connection('/field_command', 'magcal_msgs/msg/FieldCommand',
                                    typestore=store)
        mag = writer.add_connection('/magnetic_field', 'sensor_msgs/msg/MagneticField',
                                    typestore=store)
        t0 = 10 * 10**9
        for k in range(steps + 1):
            start = t0 + k * 600_000_000
            field = fields[k] if k < steps else np.zeros(3)
            for settled, stamp in ((False, start), (True, start + 100_000_000)):
                if k == steps and settled:
                    continue
                msg = T['magcal_msgs/msg/FieldCommand'](
                    header=header(stamp, 'coil'), step_index=k, step_count=steps,
                    field=T['geometry_msgs/msg/Vector3'](x=field[0], y=field[1], z=field[2]),
                    settled=settled, sequence_id=3)
                writer.write(cmd, stamp, store.serialize_cdr(msg, 'magcal_msgs/msg/FieldCommand'))
        for i in range(steps * 60 + 20):
            stamp = t0 + i * 10_000_000
            k = min(i // 60, steps - 1)
            raw = gain @ fields[k] + np.array([1e-7, 2e-7, -1e-7]) + 1e-9 * rng.standard_normal(3)
            msg = T['sensor_msgs/msg/MagneticField'](
                header=header(stamp, 'mag'),
                magnetic_field=T['geometry_msgs/msg/Vector3'](x=raw[0], y=raw[1], z=raw[2]),
                magnetic_field_covariance=np.zeros(9))
            writer.write(mag, stamp + 1000,
                         store.serialize_cdr(msg, 'sensor_msgs/msg/MagneticField'))


def _wait_for_line(proc, text: str, timeout: float) -> str:
    """Read ``proc``'s stderr until it holds ``text``; return what was read.

    Reads the pipe's descriptor itself (no buffering ahead of ``communicate``). Fails the
    test when the process ends or ``timeout`` [s] passes first.
    """
    import selectors
    import time

    read = b''
    fd = proc.stderr.fileno()
    end = time.monotonic() + timeout
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while time.monotonic() < end and text.encode() not in read:
            if selector.select(timeout=end - time.monotonic()):
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                read += chunk
    if text.encode() in read:
        return read.decode(errors='replace')
    proc.kill()
    raise AssertionError(f'no {text!r} from the process within {timeout:g} s: '
                         + read.decode(errors='replace') + proc.communicate()[1])


@pytest.mark.ros
def test_a_bag_written_by_plain_rosbags_replays_into_a_running_node_and_fits(
        tmp_path, capsys):
    """Also: magcal record (discovery by type, sqlite3) of the replay, and --rate 4."""
    import signal
    import subprocess
    import sys

    from magcal_node.cli.ros_graph import NodeProcess, ros_args

    bag = tmp_path / 'plain'
    _write_plain_rosbags_session(bag)
    assert main(['fit', str(bag), '--json']) == 0
    offline = json.loads(capsys.readouterr().out)
    assert offline['n_samples'] == 12
    node = NodeProcess('calibration_node', 'magcal_node', 'calibration_node',
                       ros_args('calibration_node', namespace='/target',
                                params={'reliable_input': True}),
                       tmp_path / 'logs', env=dict(os.environ))
    recorded = tmp_path / 'recorded'
    recorder = subprocess.Popen([sys.executable, '-m', 'magcal_node.cli', 'record',
                                 str(recorded), '--storage', 'sqlite3'],
                                stderr=subprocess.PIPE, text=True)
    # The replay starts once the recorder says it records (its Ctrl-C handler is set by
    # then): on a busy machine its start-up can outlast both replays, and a SIGINT during
    # its imports is an interrupted start (exit 130), not a recording that ends.
    recorder_start = _wait_for_line(recorder, 'magcal record: recording into', 120.0)
    try:
        results = []
        for rate in ('0', '4'):
            code = main(['replay', str(bag), '--json', '--target', '/target/calibration_node',
                         '--rate', rate])
            captured = capsys.readouterr()
            assert code == 0, captured.err + node.log_tail()
            node_counts, bag_counts = _replay_counts(captured.err)
            assert node_counts == bag_counts
            results.append(json.loads(captured.out))
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder_err = recorder_start + recorder.communicate(timeout=30)[1]
        node.stop()
    for replayed in results:
        assert _relative(replayed['matrix'], offline['matrix']) < SAME
        assert _relative(replayed['offset_T'], offline['offset_T']) < SAME
    assert recorder.returncode == 0, recorder_err
    assert [p.name for p in tmp_path.iterdir() if 'partial' in p.name] == []
    meta = yaml.safe_load((recorded / 'metadata.yaml').read_text())
    meta = meta['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'sqlite3'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts['/target/field_command'] > 0 and counts['/target/magnetic_field'] > 0
    assert counts['/target/calibration_node/calibration'] >= 1
    assert '/target/magnetic_field/calibrated' not in counts


@pytest.mark.ros
def test_session_record_gives_a_bag_whose_offline_fit_is_the_live_fit(tmp_path, capsys):
    bag = tmp_path / 'recorded'
    domain = str(int(os.environ['ROS_DOMAIN_ID']))
    # --speed 5: a busy machine can make the live node itself drop readings at 20x.
    code = main(['session', '--steps', '8', '--rng-seed', '5', '--speed', '5', '--record',
                 str(bag), '--json', '--out', str(tmp_path / 'cal.yaml'), '--domain-id',
                 domain, '--log-dir', str(tmp_path / 'logs')])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    live = json.loads(captured.out)
    assert not [p for p in tmp_path.iterdir() if '.partial-' in p.name]
    # The recorder took every reading the live node reduced: same counts as its last status.
    recording = bag_io.read_recording(bag)
    acc = bag_io.recording_accumulator(recording)
    status = _last_status(bag)
    assert (status.steps_seen, status.samples, status.samples_rejected) == (
        acc.steps_seen, acc.counts.used, acc.counts.rejected)
    assert main(['fit', str(bag), '--json']) == 0
    offline = json.loads(capsys.readouterr().out)
    assert offline['n_samples'] == live['n_samples'] == 8
    assert _relative(offline['matrix'], live['matrix']) < SAME
    assert _relative(offline['offset_T'], live['offset_T']) < SAME


def test_replay_of_a_bag_with_two_magnetometers_asks_for_a_topic(capsys):
    spec_path = BAGS / 'make_bags.py'
    import importlib.util
    spec = importlib.util.spec_from_file_location('make_bags', spec_path)
    make_bags = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_bags)
    with tempfile.TemporaryDirectory() as tmp:
        bag = pathlib.Path(tmp) / 'two'
        make_bags.write_synthetic_session(bag, steps=6, magnetic_topics=('/a/mag', '/b/mag'))
        assert main(['replay', str(bag)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and '/a/mag, /b/mag' in err[0] and '--topic' in err[0]


def test_fit_of_a_bag_with_two_magnetometers_takes_the_topic_named(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location('make_bags', BAGS / 'make_bags.py')
    make_bags = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_bags)
    bag = tmp_path / 'two'
    make_bags.write_synthetic_session(bag, steps=8, magnetic_topics=('/a/mag', '/b/mag'))
    assert main(['fit', str(bag), '--json']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '/a/mag, /b/mag' in err[0]
    assert main(['fit', str(bag), '--topic', '/b/mag', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['n_samples'] == 8
    assert main(['fit', str(tmp_path / 'x.csv'), '--topic', '/b/mag']) == 1
    assert 'applies to a bag' in capsys.readouterr().err


@pytest.mark.ros
def test_a_killed_recorder_leaves_no_bag_under_the_final_name(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    bag = tmp_path / 'crashed'
    recorder = subprocess.Popen([sys.executable, '-m', 'magcal_node.cli', 'record', str(bag)],
                                stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not [p for p in tmp_path.iterdir() if p.name.startswith('.crashed.partial-')]:
        assert recorder.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    recorder.send_signal(signal.SIGKILL)
    recorder.communicate(timeout=10)
    assert not bag.exists()
    with pytest.raises(bag_io.NotABagError):
        bag_io.read_recording(bag)
