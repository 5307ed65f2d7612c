"""The layout's rules, read from the source: only riemannian_planner/ros imports ROS, and imports
run one way (core <- compiled <- search <- ros and the tools)."""
import ast
import os

import pytest

PKG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                   'riemannian_planner')
# ament_index_python (the bundled URDFs of an installed package) is neither rclpy nor a message.
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'riemannian_planner_interfaces', 'builtin_interfaces',
               'rosidl_runtime_py', 'rosbags')
# layer -> layers it may import (the core is the package's top-level modules)
LAYERS = {'core': {'core', 'compiled'}, 'compiled': {'core', 'compiled'},
          'search': {'core', 'compiled', 'search'},
          'tools': {'core', 'compiled', 'search', 'tools'},
          'ros': {'core', 'compiled', 'search', 'ros', 'tools'},
          'reference': {'core', 'compiled', 'reference'}}
TOOLS = {'cli', 'figures', 'collision_figures', 'warm_cache', 'batch'}


def _modules():
    for dirpath, _, files in os.walk(PKG):
        for f in sorted(files):
            if f.endswith('.py'):
                yield os.path.join(dirpath, f)


def _layer(path):
    rel = os.path.relpath(path, PKG).split(os.sep)
    if len(rel) > 1:
        return rel[0]
    return 'tools' if rel[0][:-3] in TOOLS else 'core'


def _imports(path):
    """(absolute module name, line) of every import, relative ones resolved."""
    rel = os.path.relpath(path, os.path.dirname(PKG))[:-3].split(os.sep)
    package = rel[:-1] if rel[-1] != '__init__' else rel[:-1]
    tree = ast.parse(open(path).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                mod = '.'.join(base + ([node.module] if node.module else []))
                if node.module is None:
                    for a in node.names:
                        yield f'{mod}.{a.name}', node.lineno
                    continue
                yield mod, node.lineno
            else:
                yield node.module, node.lineno


def _is_ros(name):
    top = name.split('.')[0]
    return top in ROS_MODULES or top.endswith('_msgs') or top.endswith('_srvs')


@pytest.mark.parametrize('path', list(_modules()), ids=lambda p: os.path.relpath(p, PKG))
def test_only_the_ros_layer_imports_ros_and_imports_run_one_way(path):
    layer = _layer(path)
    for name, line in _imports(path):
        where = f'{os.path.relpath(path, PKG)}:{line} imports {name}'
        if layer != 'ros':
            assert not _is_ros(name), where
        if name.startswith('riemannian_planner.'):
            parts = name.split('.')
            target = parts[1] if parts[1] in ('compiled', 'search', 'ros', 'reference') else (
                'tools' if parts[1] in TOOLS else 'core')
            assert target in LAYERS[layer], f'{where} ({layer} -> {target})'
