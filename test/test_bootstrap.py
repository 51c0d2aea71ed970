"""The bootstrap is idempotent: once built, a second run installs and builds nothing."""

from __future__ import annotations

import subprocess


def test_second_bootstrap_does_nothing(repo_root):
    out = subprocess.run([str(repo_root / 'tools' / 'bootstrap.sh')], capture_output=True,
                         text=True, timeout=120, cwd=repo_root)
    assert out.returncode == 0, out.stderr
    assert 'creating .venv' not in out.stderr
    assert 'colcon build' not in out.stderr


def test_launcher_help_lists_subcommands(repo_root):
    out = subprocess.run([str(repo_root / 'magcal'), '--help'], capture_output=True, text=True,
                         timeout=120, cwd=repo_root)
    assert out.returncode == 0, out.stderr
    assert 'session' in out.stdout and 'fit' in out.stdout


def test_launcher_rejects_unknown_subcommand_in_one_line(repo_root):
    out = subprocess.run([str(repo_root / 'magcal'), 'frobnicate'], capture_output=True,
                         text=True, timeout=120, cwd=repo_root)
    assert out.returncode == 2
    assert 'Traceback' not in out.stderr
    assert "invalid choice: 'frobnicate'" in out.stderr
