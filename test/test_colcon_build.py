"""The workspace also builds with colcon (colcon-core + colcon-ros from PyPI) as ament_python."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['tse_bringup', 'tse_drivers', 'tse_hmi', 'tse_ident', 'tse_mpc', 'tse_sim']


@pytest.mark.colcon
def test_colcon_build_installs_every_package(tmp_path):
    colcon = Path(sys.executable).with_name('colcon')
    assert colcon.exists(), 'colcon-core is part of the pinned requirements'
    src = tmp_path / 'src'
    shutil.copytree(ROOT / 'src', src, ignore=shutil.ignore_patterns(
        '*.egg-info', '__pycache__', 'build'))
    res = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build', '--base-paths', str(src),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
        env={**os.environ, 'PYTHONWARNINGS': 'ignore'})
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    finished = {line.split()[2] for line in res.stdout.splitlines()
                if line.startswith('Finished <<<')}
    assert finished == set(PACKAGES), res.stdout
    install = tmp_path / 'install'
    for pkg in PACKAGES:
        assert (install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages'
                / pkg).exists()
        assert (install / pkg / 'share' / pkg / 'package.xml').exists()
    assert (install / 'tse_sim' / 'lib' / 'tse_sim' / 'sim_node').exists()
    assert (install / 'tse_bringup' / 'lib' / 'tse_bringup' / 'recorder_node').exists()
    site = next((install / 'tse_bringup' / 'lib').glob('python3*/site-packages'))
    assert (site / 'tse_bringup' / 'config' / 'fastdds_loopback.xml').exists()
    # The colcon-installed package imports and finds its package data without the ament index.
    code = ('from tse_bringup.middleware import loopback_profile_path as p; '
            'import tse_bringup; print(p(), tse_bringup.__file__)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env={**os.environ, 'PYTHONPATH': str(site)}, cwd=tmp_path, timeout=60)
    assert out.returncode == 0, out.stderr
    assert str(site) in out.stdout
