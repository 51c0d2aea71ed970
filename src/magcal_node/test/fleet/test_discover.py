"""The logs of a fleet: sources, globs, --vehicle patterns and content hashes (no Dask)."""

from __future__ import annotations

import os

import pytest

from magcal_node.fleet.discover import (content_hash, discover_logs, expand_sources,
                                        FleetError, VehicleRule)


def make_tree(root):
    """Write a small tree: two vehicles' bags (directories) and CSVs, and files to skip."""
    for vehicle in ('alpha', 'bravo'):
        bag = root / vehicle / 'day1' / 'log_a'
        bag.mkdir(parents=True)
        (bag / 'metadata.yaml').write_text(f'{vehicle} a')
        (bag / 'log_a_0.mcap').write_bytes(vehicle.encode() * 10)
        (root / vehicle / 'day1' / 'log_b.csv').write_text(f't,bx,by,bz\n{vehicle}\n')
    (root / 'alpha' / 'notes.txt').write_text('not a log')
    (root / 'alpha' / '.hidden.csv').write_text('skipped')


def test_a_directory_gives_its_bags_and_log_files_once(tmp_path):
    """A bag directory is one log (its .mcap inside is not another); other files are skipped."""
    make_tree(tmp_path)
    logs = expand_sources([str(tmp_path), str(tmp_path / 'alpha')])
    names = [os.path.relpath(p, tmp_path) for p in logs]
    assert names == ['alpha/day1/log_a', 'alpha/day1/log_b.csv', 'bravo/day1/log_a',
                     'bravo/day1/log_b.csv']


def test_glob_patterns_and_missing_sources(tmp_path):
    """``**`` spans directories; a pattern matching nothing and a missing path are errors."""
    make_tree(tmp_path)
    logs = expand_sources([str(tmp_path / '**' / '*.csv')])
    assert [p.parent.parent.name for p in logs] == ['alpha', 'bravo']
    with pytest.raises(FleetError, match='matches no file'):
        expand_sources([str(tmp_path / '*.ulg')])
    with pytest.raises(FleetError, match='no such file'):
        expand_sources([str(tmp_path / 'missing')])
    (tmp_path / 'empty').mkdir()
    with pytest.raises(FleetError, match='no logs in'):
        expand_sources([str(tmp_path / 'empty')])


def test_vehicle_from_a_path_pattern_the_folder_or_a_fit_field(tmp_path):
    """``{vehicle}/day*/*`` names the vehicle; by default the log's folder; field: after."""
    make_tree(tmp_path)
    logs = discover_logs([str(tmp_path)], VehicleRule('{vehicle}/day*/*'))
    assert [log.vehicle for log in logs] == ['alpha', 'alpha', 'bravo', 'bravo']
    assert [log.vehicle for log in discover_logs([str(tmp_path)])] == ['day1'] * 4
    # ** may span no folder: the shortest end of the path that matches names the vehicle.
    deep = discover_logs([str(tmp_path)], VehicleRule('{vehicle}/**/log_*'))
    assert [log.vehicle for log in deep] == ['day1'] * 4
    deep = discover_logs([str(tmp_path)], VehicleRule('{vehicle}/**/day1/log_*'))
    assert [log.vehicle for log in deep] == ['alpha', 'alpha', 'bravo', 'bravo']
    with pytest.raises(FleetError, match='does not match the log'):
        discover_logs([str(tmp_path)], VehicleRule('{vehicle}/*.mcap'))
    rule = VehicleRule('field:frame_id')
    assert rule.from_path(tmp_path / 'x.csv') == ''
    assert rule.from_fit('', {'frame_id': 'drone7'}) == 'drone7'
    assert rule.from_fit('', None) == ''
    # meta:NAME: a bag's custom_data (rosbag2 metadata.yaml) names the vehicle.
    bag = tmp_path / 'alpha' / 'day1' / 'log_a'
    (bag / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  version: 9\n  custom_data:\n    robot: r2d2\n')
    rule = VehicleRule('meta:robot')
    assert [log.vehicle for log in discover_logs([str(tmp_path)], rule)] == [
        'r2d2', '', '', '']
    for bad in ('vehicles/*.mcap', '{vehicle}/{vehicle}', 'field:', 'meta:'):
        with pytest.raises(FleetError):
            VehicleRule(bad)


def test_the_content_hash_follows_the_content_not_the_name(tmp_path):
    """Copying a log keeps its hash; changing one byte of a bag's storage changes it."""
    make_tree(tmp_path)
    bag = tmp_path / 'alpha' / 'day1' / 'log_a'
    copy = tmp_path / 'copy'
    copy.mkdir()
    for file in bag.iterdir():
        (copy / file.name).write_bytes(file.read_bytes())
    assert content_hash(copy) == content_hash(bag)
    assert content_hash(tmp_path / 'bravo' / 'day1' / 'log_a') != content_hash(bag)
    (copy / 'log_a_0.mcap').write_bytes(b'x' + (copy / 'log_a_0.mcap').read_bytes()[1:])
    assert content_hash(copy) != content_hash(bag)
    csv = tmp_path / 'alpha' / 'day1' / 'log_b.csv'
    assert len(content_hash(csv)) == 64 and content_hash(csv) != content_hash(bag)
