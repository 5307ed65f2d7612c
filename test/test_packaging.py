"""package.xml and setup.py agree; the core imports without ROS."""
import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _setup_call():
    tree = ast.parse(open(os.path.join(ROOT, 'setup.py')).read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', '') == 'setup':
            return {kw.arg: kw.value for kw in node.keywords}
    raise AssertionError('no setup() call in setup.py')


def _dist():
    from importlib.metadata import distribution
    return distribution('riemannian_planner')


def test_name_and_version_agree():
    xml = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    assert xml.get('format') == '3'
    kw = _setup_call()
    assert ast.literal_eval(kw['version']) == xml.findtext('version')
    dist = _dist()
    assert dist.metadata['Name'].replace('-', '_') == xml.findtext('name') == 'riemannian_planner'
    assert dist.version == xml.findtext('version')
    assert xml.findtext('export/build_type') == 'ament_python'


def test_dependencies_declared():
    xml = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    deps = {e.text for e in xml if e.tag.endswith('depend')}
    for required in ('rclpy', 'sensor_msgs', 'trajectory_msgs', 'std_msgs', 'builtin_interfaces',
                     'riemannian_planner_interfaces', 'ament_index_python'):
        assert required in deps, required
    # every ROS interface package the node, the tools or the examples import
    import re
    imported = set()
    for folder in ('riemannian_planner', 'examples'):
        for dirpath, _, files in os.walk(os.path.join(ROOT, folder)):
            for name in files:
                if name.endswith('.py'):
                    with open(os.path.join(dirpath, name)) as f:
                        imported |= set(re.findall(r'^\s*from (\w+)\.(?:msg|srv|action) import',
                                                   f.read(), re.M))
    assert imported and not imported - deps, sorted(imported - deps)


def test_entry_points_installed():
    eps = {ep.name: ep.value for ep in _dist().entry_points if ep.group == 'console_scripts'}
    assert eps['riemannian_planner_node'] == 'riemannian_planner.ros.node:main'
    assert eps['riemannian-plan'] == 'riemannian_planner.cli:main'
    for name in eps:
        assert os.access(os.path.join(sys.prefix, 'bin', name), os.X_OK), name


def test_data_files_cover_marker_package_xml_and_config():
    text = ast.unparse(_setup_call()['data_files'])
    assert "'resource/' + package_name" in text and "'package.xml'" in text
    assert "tree('config')" in text
    for path in ('resource/riemannian_planner', 'package.xml', 'config/planner.yaml',
                 'config/urdf/ur5.urdf', 'config/urdf/two_link.urdf'):
        assert os.path.isfile(os.path.join(ROOT, path)), path
    # What colcon installed from them, under share/.
    share = os.path.join(ROOT, 'install', 'riemannian_planner', 'share')
    assert os.path.isfile(os.path.join(share, 'ament_index', 'resource_index', 'packages',
                                       'riemannian_planner'))
    for path in ('package.xml', 'config/planner.yaml', 'config/urdf/ur5.urdf',
                 'config/urdf/two_link.urdf'):
        assert os.path.isfile(os.path.join(share, 'riemannian_planner', path)), path


def test_core_imports_without_rclpy():
    code = ('import sys\n'
            'class Block:\n'
            '    def find_spec(self, name, path=None, target=None):\n'
            '        if name.split(".")[0] in ("rclpy", "sensor_msgs", "trajectory_msgs",'
            ' "std_msgs", "riemannian_planner_interfaces", "builtin_interfaces"):\n'
            '            raise ImportError("blocked " + name)\n'
            'sys.meta_path.insert(0, Block())\n'
            'import riemannian_planner.model, riemannian_planner.geometry, '
            'riemannian_planner.pmp, riemannian_planner.shooting, riemannian_planner.direct, '
            'riemannian_planner.search, riemannian_planner.result, riemannian_planner.cli, '
            'riemannian_planner.batch\n'
            'print("ok")\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok'
