"""Map the ROS wheels' foreign include paths to this machine (ENVIRONMENT.md item 4).

The CMake exports shipped in the ``ros-*`` wheels (``share/*/cmake/*Export.cmake``) name the
include directories of the machine that built them (a manylinux image). CMake refuses imported
targets whose include directories do not exist, so each foreign path is replaced by this
interpreter's include directory and this venv's numpy include directory. Running it again is a
no-op: only files that still contain a foreign path are rewritten.
"""
import pathlib
import sys
import sysconfig

import numpy

FOREIGN_PREFIX = '/opt/python/cp311-cp311'


def mapping() -> dict:
    py_include = sysconfig.get_paths()['include']
    return {
        f'{FOREIGN_PREFIX}/lib/python3.11/site-packages/numpy/_core/include': numpy.get_include(),
        f'{FOREIGN_PREFIX}/include/python3.11': py_include,
    }


def main(venv: str) -> int:
    table = mapping()
    changed = 0
    for path in sorted(pathlib.Path(venv, 'share').glob('*/cmake/*.cmake')):
        text = path.read_text()
        if FOREIGN_PREFIX not in text:
            continue
        for old, new in table.items():
            text = text.replace(old, new)
        path.write_text(text)
        changed += 1
    left = [p for p in pathlib.Path(venv, 'share').glob('*/cmake/*.cmake')
            if FOREIGN_PREFIX in p.read_text()]
    if left:
        print(f'unmapped foreign paths remain in {left[0]} and {len(left) - 1} more',
              file=sys.stderr)
        return 1
    print(f'mapped foreign include paths in {changed} CMake files', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1]))
