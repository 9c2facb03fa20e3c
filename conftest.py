"""Suite-wide: which tests may share the two cores and which run alone.

Tests that start processes (nodes, graphs, command-line tools), servers (OPC UA, Modbus, HTTP)
or a browser are marked ``serial``: their timing checks need the CPU they measure, so
``scripts/test.sh`` runs them one at a time. Every other test is pure computation on the
cores' modules and runs on both cores (pytest-xdist). A module is ``serial`` when its source
names one of :data:`SERIAL_HINTS`; the classification is printed by
``pytest --collect-only -m serial -q``.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pytest

SERIAL_HINTS = ('rclpy', 'NodeSubprocess', 'GraphLauncher', 'TestNode', 'subprocess',
                'tse_bringup.testing', 'ros_processes', 'domain_id', 'chromium', 'socat',
                'asyncua', 'pymodbus', 'Server(', 'launcher', 'cli.main(')


@lru_cache(maxsize=None)
def _is_serial(path: Path) -> bool:
    try:
        text = path.read_text(encoding='utf-8')
    except OSError:
        return True
    conftests = [p / 'conftest.py' for p in path.parents if (p / 'conftest.py').is_file()
                 and p != Path(__file__).parent]
    fixtures = ''.join(c.read_text(encoding='utf-8') for c in conftests[:1])
    # a module using a fixture of its folder's conftest that starts processes is serial too
    return any(h in text for h in SERIAL_HINTS) or (
        any(h in fixtures for h in SERIAL_HINTS)
        and any(name in text for name in _fixture_names(fixtures)))


def _fixture_names(conftest_text: str) -> list[str]:
    names, grab = [], False
    for line in conftest_text.splitlines():
        if line.startswith('@pytest.fixture'):
            grab = True
        elif grab and line.startswith('def '):
            names.append(line[4:].split('(')[0])
            grab = False
    return names


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _is_serial(Path(str(item.path))):
            item.add_marker(pytest.mark.serial)
