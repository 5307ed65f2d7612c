"""Shared fixtures: the project's robots and planners, built once per test session."""
import glob
import os
import sys

import numpy as np
import pytest

# Unit tests run the interpreted CasADi functions (compiling each test's systems would only
# slow them down); test_codegen.py checks the compiled path against them. Node processes the
# tests start inherit this too.
os.environ.setdefault('RIEMANNIAN_PLANNER_COMPILE', 'off')

from riemannian_planner.model import RobotModel, bundled_urdf  # noqa: E402 (after the setting)
from riemannian_planner.search import Planner, PlannerSettings  # noqa: E402

UR5_ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
UR5_WRIST_LOCK = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}
PAPER_TWO_LINK = (np.array([np.pi / 2, -3 * np.pi / 4]), np.array([3 * np.pi / 4, -3 * np.pi / 4]))
PAPER_UR5 = (np.array([0.1, 0.1, np.pi / 2]), np.array([np.pi / 2, -1.0, 1.0]))


def example_robot_data_ur5() -> str:
    hits = glob.glob(os.path.join(sys.prefix, 'lib', 'python3*', 'site-packages', 'cmeel.prefix',
                                  'share', 'example-robot-data', 'robots', 'ur_description',
                                  'urdf', 'ur5_robot.urdf'))
    if not hits:
        raise FileNotFoundError('example-robot-data UR5 not installed (see requirements.txt)')
    return hits[0]


@pytest.fixture(scope='session')
def two_link():
    return RobotModel(bundled_urdf('two_link'))


@pytest.fixture(scope='session')
def ur5_arm():
    return RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_WRIST_LOCK)


@pytest.fixture(scope='session')
def two_link_planner(two_link):
    return Planner(two_link, PlannerSettings(enforce_limits=False))


@pytest.fixture(scope='session')
def ur5_planner(ur5_arm):
    return Planner(ur5_arm, PlannerSettings(enforce_limits=False))


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs: a disk that really fills up (ENOSPC) and really turns read-only (EROFS).
    Root ignores file modes, so a chmod'ed directory would not do (the node tests' log disk)."""
    import subprocess
    from ros_helpers import mount
    where = tmp_path / 'disk'
    where.mkdir()
    done = mount('-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(where))
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here: {done.stderr.strip()}')
    try:
        yield where
    finally:
        subprocess.run(['umount', '-l', str(where)], capture_output=True)


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def pytest_configure(config):
    config.addinivalue_line('markers', 'slow: a test that takes more than a minute')
    # The ament linters' tests (test_flake8.py, test_pep257.py); the ament_lint plugins register
    # these too, when they are installed.
    config.addinivalue_line('markers', 'linter: a linter run as a test')
    config.addinivalue_line('markers', 'flake8: the ament_flake8 check')
    config.addinivalue_line('markers', 'pep257: the ament_pep257 check')
