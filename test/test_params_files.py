"""Every shipped params file loads through --params-file and every key in it is declared.

rclpy silently ignores a params-file key that no node declares; our nodes refuse it
(TseNode), so constructing each node with its file proves every key is real. Convention: a
params file named ``<package>/config/<module>[.<variant>].params.yaml`` belongs to
``<package>.<module>``.
"""
from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.context import Context

from tse_bringup.base_node import ParamFileError, TseNode

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted(ROOT.glob('src/tse_*/tse_*/config/*.params.yaml'))


def _node_class(module_name: str) -> type:
    module = importlib.import_module(module_name)
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, TseNode) and c is not TseNode and c.__module__ == module_name]
    # a module may also hold the base class its node shares with others (ControllerNodeBase)
    classes = [c for c in classes if not any(o is not c and issubclass(o, c) for o in classes)]
    assert len(classes) == 1, f'{module_name} should define one node class, found {classes}'
    return classes[0]


def _keys(tree: dict, prefix: str = '') -> set[str]:
    out = set()
    for k, v in tree.items():
        if isinstance(v, dict):
            out |= _keys(v, f'{prefix}{k}.')
        else:
            out.add(prefix + k)
    return out


def test_there_are_params_files():
    assert FILES, 'the packages ship params files'


@pytest.mark.parametrize('path', FILES, ids=[p.name for p in FILES])
def test_params_file_keys_all_declared(path: Path, domain_id, tmp_path):
    package = path.parents[1].name
    module = f"{package}.{path.name.removesuffix('.params.yaml').split('.')[0]}"
    cls = _node_class(module)
    data = yaml.safe_load(path.read_text())
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = cls(context=ctx, cli_args=['--ros-args', '--params-file', str(path)])
        try:
            for section in data.values():
                for key in _keys(section['ros__parameters']):
                    assert node.has_parameter(key), f'{path.name}: {key} not declared'
                    value = node.get_parameter(key).value
                    assert value is not None
        finally:
            node.destroy_node()
        broken = {k: {'ros__parameters': {**v['ros__parameters'], 'no_such_key': 1}}
                  for k, v in data.items()}
        tmp = tmp_path / 'broken.params.yaml'
        tmp.write_text(yaml.safe_dump(broken))
        with pytest.raises(ParamFileError, match='no_such_key'):
            cls(context=ctx, cli_args=['--ros-args', '--params-file', str(tmp)])
    finally:
        rclpy.try_shutdown(context=ctx)
