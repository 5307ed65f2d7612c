"""pep257 (pydocstyle) over the package, as ROS packages run it (the ament_python template's test).

ament_pep257 checks the current directory, the package root when scripts/test.sh or colcon test
runs the tests. It reads no configuration file; why the project's conventions change these codes
is in setup.cfg.
"""
from ament_pep257.main import main
import pytest

PROJECT_CONVENTIONS = ['--add-select', 'D212',
                       '--add-ignore', 'D205', 'D209', 'D213', 'D400', 'D401', 'D403', 'D406',
                       'D407', 'D413', 'D415']
NOT_SOURCE = ['--exclude', 'build', 'install', 'log', 'cache', 'out']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    # The template's argv is ['.', 'test']: test/ is in '.' already, and would be checked twice.
    rc = main(argv=['.', *PROJECT_CONVENTIONS, *NOT_SOURCE])
    assert rc == 0, 'Found code style errors / warnings'
