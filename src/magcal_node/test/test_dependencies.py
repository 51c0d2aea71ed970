"""magcal_node imports nothing of helmholtz_sim, and its package.xml declares what it imports.

The simulated lab (helmholtz_sim) depends on magcal_node, never the other way (issue 27): not
at module level, not lazily inside a function, not in a launch file, not in package.xml.
``make lint`` checks the same with import-linter (.importlinter, contract no-simulated-lab);
this scan reads every module's source, so it holds where the workspace is not built too.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from dependency_checks import (code_files, declared_dependencies, importers_of,  # noqa: E402
                               imports_of, undeclared)

LAB = 'helmholtz_sim'


def test_no_module_of_magcal_node_imports_the_simulated_lab():
    files = code_files('magcal_node')
    assert len(files) > 100 and any(p.name == 'orbit_bag.py' for p in files)
    assert importers_of(files, LAB) == []


def test_the_scan_finds_a_lazy_import_of_the_lab_inside_a_function(tmp_path):
    module = tmp_path / 'probe.py'
    module.write_text('"""A module."""\n\n\ndef f():\n    """Import late."""\n'
                      '    from helmholtz_sim.coil_model import CoilErrors\n'
                      '    import helmholtz_sim.geomagnetic\n    return CoilErrors\n')
    assert importers_of([module], LAB) == [f'{module}: helmholtz_sim.coil_model',
                                           f'{module}: helmholtz_sim.geomagnetic']
    (tmp_path / 'other.py').write_text('import helmholtz_simulator\nfrom . import x\n')
    assert importers_of([tmp_path / 'other.py'], LAB) == []
    assert imports_of(tmp_path / 'other.py') == {'helmholtz_simulator'}


def test_package_xml_declares_what_magcal_node_imports_and_not_the_lab():
    assert undeclared('magcal_node') == {}
    everything = declared_dependencies(
        'magcal_node', ('depend', 'exec_depend', 'build_depend', 'test_depend'))
    assert LAB not in everything
