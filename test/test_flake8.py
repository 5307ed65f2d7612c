"""flake8 over the package, as ROS packages run it (the ament_python template's test).

ament_flake8 checks the current directory, the package root when scripts/test.sh or colcon test
runs the tests, with the [flake8] section of setup.cfg.
"""
from ament_flake8.main import main_with_errors
import pytest


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=['--config', 'setup.cfg'])
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
