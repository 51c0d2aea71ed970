"""``magcal fit BAG --field ...`` of bags without coil steps: a robot's ``/imu/mag``.

The shipped hand-turned QMC5883L bag equals the CSV fit of the same numbers; bags written
here with plain rosbags calls check the topic choice and that other topics are not read.
"""

from __future__ import annotations

import importlib.util
import io
import json
import pathlib

import numpy as np
from numpy.testing import assert_allclose
import pytest

from magcal_node.ingest import bags as bag_io, free_bag, sources
from magcal_node.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
HANDHELD = BAGS / 'handheld_qmc5883l'
#: Agreement asked of the bag's and the CSV's coefficients (relative, per parameter).
SAME = 1e-9

#: The simulated robot's sensor: calibrated = M (raw - b), raw = inv(M) B + b + noise [T].
MATRIX = np.array([[1.05, 0.02, -0.01], [0.0, 0.97, 0.015], [0.0, 0.0, 1.02]])
OFFSET = np.array([4.0e-6, -2.5e-6, 1.2e-6])
FIELD = 48.0e-6
NOISE = 50e-9


def _make_bags():
    spec = importlib.util.spec_from_file_location('make_bags', BAGS / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _readings(n: int, rng_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (stamps [ns], raw [T]) of the simulated sensor turned over the whole sphere."""
    rng = np.random.default_rng(rng_seed)
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    raw = (np.linalg.solve(MATRIX, (FIELD * u).T).T + OFFSET
           + NOISE * rng.standard_normal((n, 3)))
    stamps = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    return stamps, raw


def write_robot_bag(path: pathlib.Path, topics=('/imu/mag',), n: int = 600, rng_seed: int = 0,
                    storage: str = 'mcap', images: int = 0, variance: float = 0.0,
                    custom_topic: bool = False, frames=('imu_link',)) -> None:
    """Write a robot's bag with plain rosbags calls: MagneticField topics, maybe Images."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    types = typestore.types
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3

    def header(ns: int, frame: str):
        return types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame)

    with Writer(path, version=9, storage_plugin=plugin) as writer:
        messages = []
        for k, topic in enumerate(topics):
            conn = writer.add_connection(topic, bag_io.MAGNETIC_FIELD, typestore=typestore)
            stamps, raw = _readings(n, rng_seed + k)
            cov = np.diag([variance] * 3).ravel()
            for i, (stamp, (x, y, z)) in enumerate(zip(stamps.tolist(), raw.tolist())):
                msg = types[bag_io.MAGNETIC_FIELD](
                    header=header(stamp, frames[i % len(frames)]),
                    magnetic_field=types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
                    magnetic_field_covariance=cov)
                messages.append((stamp, conn, typestore.serialize_cdr(msg,
                                                                      bag_io.MAGNETIC_FIELD)))
        if images:
            conn = writer.add_connection('/camera/image_raw', 'sensor_msgs/msg/Image',
                                         typestore=typestore)
            for i in range(images):
                stamp = 1_700_000_000_000_000_000 + i * 1_000_000_000
                msg = types['sensor_msgs/msg/Image'](
                    header=header(stamp, 'camera'), height=480, width=640,
                    encoding='rgb8', is_bigendian=0, step=1920,
                    data=np.full(480 * 1920, i, dtype=np.uint8))
                messages.append((stamp, conn,
                                 typestore.serialize_cdr(msg, 'sensor_msgs/msg/Image')))
        if custom_topic:
            # A vendor type whose definition the bag lacks: it cannot be decoded at all.
            conn = writer.add_connection('/vendor/blob', 'acme_msgs/msg/Blob', msgdef='',
                                         rihs01='RIHS01_' + '0' * 64)
            messages.append((1_700_000_000_000_000_000, conn, b'\x00\x01\x00\x00garbage'))
        for stamp, conn, data in sorted(messages, key=lambda m: m[0]):
            writer.write(conn, stamp, bytes(data))


def _fit_json(capsys, *args) -> dict:
    status = main(['fit', *map(str, args), '--json'])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    return json.loads(captured.out)


def test_the_handheld_bag_equals_the_csv_fit_of_the_same_samples(tmp_path, capsys):
    make_bags = _make_bags()
    stamps, field = make_bags.handheld_samples(
        make_bags.REALDATA / 'qmc5883l_handheld' / 'filtered.csv')
    csv = tmp_path / 'handheld_T.csv'
    np.savetxt(csv, np.column_stack([stamps * 1e-9, field]), delimiter=',', fmt='%.17g',
               header='t,bx,by,bz', comments='')
    from_bag = _fit_json(capsys, HANDHELD, '--field', '50uT')
    from_csv = _fit_json(capsys, csv, '--field', '50uT')
    assert from_bag['n_samples'] == from_csv['n_samples'] == len(stamps) == 22745
    assert from_bag['n_rejected'] == from_csv['n_rejected']
    for name, value in from_csv['parameters'].items():
        assert_allclose(from_bag['parameters'][name], value, rtol=SAME, atol=0, err_msg=name)
    assert_allclose(from_bag['offset_T'], from_csv['offset_T'], rtol=SAME, atol=0)
    # The nominal gain (12000 LSB/G) makes the field far too small (a half-range of 6-14 uT
    # per axis for the Earth's ~50 uT): the fit scales it up to the --field modulus.
    assert np.all(np.ptp(field, axis=0) / 2 < 0.3 * 50e-6)
    assert min(np.diag(np.asarray(from_bag['matrix']))) > 1.5


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_with_only_imu_mag_fits_the_simulated_hard_iron(tmp_path, capsys, storage):
    bag = tmp_path / 'robot'
    write_robot_bag(bag, storage=storage, variance=NOISE ** 2)
    result = _fit_json(capsys, bag, '--field', f'{FIELD * 1e9}nT')
    assert result['n_samples'] == 600
    offset, std = np.asarray(result['offset_T']), result['std']
    # The hard iron b (no rotation of M changes it), within 4 of its reported sigma; the
    # soft iron M too, as MATRIX is upper triangular like the scalar fit's M.
    sigma = np.array([std['b_x'], std['b_y'], std['b_z']])
    assert np.all(np.abs(offset - OFFSET) < 4 * sigma), (offset - OFFSET, sigma)
    assert np.all(sigma < 10e-9)
    matrix = np.asarray(result['matrix'])
    names = ('M_xx', 'M_xy', 'M_xz', 'M_yy', 'M_yz', 'M_zz')
    rows, cols = np.triu_indices(3)
    for name, i, j in zip(names, rows, cols):
        assert abs(matrix[i, j] - MATRIX[i, j]) < 4 * std[name], name
    # The covariance the messages carry is the noise the fit was given.
    data = sources.load_bag(bag)
    assert_allclose(data.raw_std, NOISE, rtol=1e-12)
    assert data.frame_id == 'imu_link' and data.time[1] - data.time[0] == pytest.approx(0.01)


def test_two_magnetometers_without_topic_is_one_line_naming_both(tmp_path, capsys):
    bag = tmp_path / 'two'
    write_robot_bag(bag, topics=('/imu/mag', '/compass/mag'), n=50)
    assert main(['fit', str(bag), '--field', '48uT']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '/compass/mag, /imu/mag' in err[0] and '--topic' in err[0]
    assert main(['fit', str(bag), '--field', '48uT', '--topic', '/imu/mag', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['n_samples'] == 50


def test_a_topic_that_is_missing_or_not_magnetic_field_names_the_ones_there_are(
        tmp_path, capsys):
    bag = tmp_path / 'robot'
    write_robot_bag(bag, n=50, images=1)
    for topic, what in (('/mag', 'no topic /mag'),
                        ('/camera/image_raw', 'is sensor_msgs/msg/Image')):
        assert main(['report', str(bag), '--field', '48uT', '--topic', topic,
                     '--out', str(tmp_path / 'r')]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0] and 'MagneticField topics: /imu/mag' in err[0]


def test_other_large_topics_are_not_read(tmp_path, capsys, monkeypatch):
    from rosbags.rosbag2 import Reader

    bag = tmp_path / 'robot'
    write_robot_bag(bag, n=300, images=3, custom_topic=True)
    assert sum(p.stat().st_size for p in bag.iterdir()) > 3 * 921_600
    read: list[str] = []
    original = Reader.messages

    def spy(self, *args, **kwargs):
        for conn, log_ns, data in original(self, *args, **kwargs):
            read.append(conn.topic)
            yield conn, log_ns, data

    monkeypatch.setattr(Reader, 'messages', spy)
    # The vendor topic has no definition: decoding it would fail the whole bag.
    result = _fit_json(capsys, bag, '--field', '48uT')
    assert result['success'] and result['n_samples'] == 300
    assert set(read) == {'/imu/mag'} and len(read) == 300


def test_the_progress_line_is_drawn_on_a_terminal_only():
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    shown, hidden = Terminal(), io.StringIO()
    for stream in (shown, hidden):
        free = free_bag.read_free_readings(
            HANDHELD, progress=lambda label, total, s=stream: free_bag.Progress(label, total, s))
        assert len(free.readings) == 22745
    assert shown.getvalue().rstrip().endswith('/imu/mag: [' + '#' * 30
                                              + '] 22745 / 22745 messages (100 %)')
    assert hidden.getvalue() == ''


def test_field_igrf_takes_the_date_of_wall_clock_stamps_and_needs_a_site(tmp_path, capsys):
    bag = tmp_path / 'robot'
    write_robot_bag(bag, n=100)
    assert main(['fit', str(bag), '--field', 'igrf']) == 1
    assert '--site' in capsys.readouterr().err
    assert main(['fit', str(bag), '--field', 'igrf', '--site', '55.6,11.7', '--json']) == 0
    captured = capsys.readouterr()
    # 1.7e9 s since 1970 is 2023-11-14 UTC.
    assert 'on 2023-11-14 (the first stamp)' in captured.err
    assert json.loads(captured.out)['n_samples'] == 100
    assert main(['fit', str(bag), '--field', '48uT', '--site', '55.6,11.7']) == 1
    assert 'apply to --field igrf only' in capsys.readouterr().err


def test_readings_in_several_frames_are_refused_in_one_line(tmp_path, capsys):
    bag = tmp_path / 'robot'
    write_robot_bag(bag, n=60, frames=('imu_link', 'base_link'))
    assert main(['fit', str(bag), '--field', '48uT']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 frames ('base_link', 'imu_link')" in err[0]
