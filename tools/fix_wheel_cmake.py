"""Point the ROS wheels' exported CMake targets at this interpreter's headers.

The ROS 2 Jazzy wheels on PyPI were built in a manylinux image, and their exported CMake
targets (``<venv>/share/*/cmake/*.cmake``) name that image's Python and numpy include
directories. CMake's generate step fails on paths that do not exist, so any interface package
build (rosidl) fails until they are rewritten to the paths of the interpreter that runs this
script. Rewriting is idempotent; files are replaced atomically.
"""

from __future__ import annotations

import os
import pathlib
import sys
import sysconfig
import tempfile

import numpy

BUILD_HOST_PREFIX = '/opt/python/cp311-cp311'


def replacements() -> dict[str, str]:
    """Return the build host's include paths mapped to this interpreter's."""
    version = f'python{sys.version_info.major}.{sys.version_info.minor}'
    return {
        f'{BUILD_HOST_PREFIX}/lib/{version}/site-packages/numpy/_core/include':
            numpy.get_include(),
        f'{BUILD_HOST_PREFIX}/include/{version}': sysconfig.get_paths()['include'],
    }


def fix_file(path: pathlib.Path, table: dict[str, str]) -> bool:
    """Rewrite one CMake file in place; return whether it changed."""
    text = path.read_text()
    fixed = text
    for old, new in table.items():
        fixed = fixed.replace(old, new)
    if fixed == text:
        return False
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix='.' + path.name)
    with os.fdopen(fd, 'w') as handle:
        handle.write(fixed)
    os.chmod(tmp, path.stat().st_mode & 0o777)
    os.replace(tmp, path)
    return True


def main() -> int:
    """Fix every exported CMake file under ``sys.prefix/share``."""
    table = replacements()
    share = pathlib.Path(sys.prefix) / 'share'
    changed = [p for p in sorted(share.glob('*/cmake/*.cmake')) if fix_file(p, table)]
    left = [p for p in share.glob('*/cmake/*.cmake') if BUILD_HOST_PREFIX in p.read_text()]
    if left:
        print(f'fix_wheel_cmake: {len(left)} files still name {BUILD_HOST_PREFIX}, e.g. {left[0]}',
              file=sys.stderr)
        return 1
    print(f'fix_wheel_cmake: rewrote {len(changed)} CMake files')
    return 0


if __name__ == '__main__':
    sys.exit(main())
