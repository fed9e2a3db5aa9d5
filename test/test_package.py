"""The package as ROS users get it: a colcon build's install tree, and the code's style."""

import ast
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
from xml.dom import minidom

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from catkin_pkg.package import parse_package
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def _console_scripts():
    """List the executables setup.py declares, read from its source (no setuptools run)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == \
                'console_scripts':
            return [ast.literal_eval(item).split('=')[0].strip() for item in node.value.elts]
    raise AssertionError('setup.py has no console_scripts list')


def test_every_module_with_a_main_is_an_executable():
    scripts = _console_scripts()
    assert 'study' in scripts
    assert len(scripts) == len(set(scripts))


@pytest.fixture(scope='module')
def install_tree(tmp_path_factory):
    colcon = Path(sys.executable).with_name('colcon')
    if not colcon.exists():
        pytest.fail(f'colcon is not installed next to {sys.executable}; run tools/setup.sh')
    work = tmp_path_factory.mktemp('colcon')
    source = work / 'src' / 'wmr_control'
    # Copy only what git would: a clean tree, like a fresh clone in a workspace.
    files = subprocess.run(['git', 'ls-files', '--cached', '--others', '--exclude-standard'],
                           cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    environment = dict(os.environ, PATH=f'{colcon.parent}:{os.environ["PATH"]}')
    result = subprocess.run(
        [str(colcon), 'build', '--base-paths', str(work / 'src'), '--build-base',
         str(work / 'build'), '--install-base', str(work / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=work, capture_output=True, text=True, timeout=600, env=environment)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return work / 'install' / 'wmr_control'


def test_colcon_install_tree_is_what_ros2_run_expects(install_tree):
    for script in _console_scripts():
        executable = install_tree / 'lib' / 'wmr_control' / script
        assert executable.is_file() and os.access(executable, os.X_OK), script
    assert (install_tree / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'wmr_control').is_file()
    assert (install_tree / 'share' / 'wmr_control' / 'package.xml').is_file()
    for config in list((REPO / 'config').glob('*.yaml')) + list((REPO / 'config').glob('*.json')):
        assert (install_tree / 'share' / 'wmr_control' / 'config' / config.name).is_file()
    launch_files = list((REPO / 'launch').glob('*.launch.xml'))
    assert launch_files          # ros2 launch wmr_control <file> finds them in share/
    for launch in launch_files:
        assert (install_tree / 'share' / 'wmr_control' / 'launch' / launch.name).is_file()


def _sourced_environment(install_base: Path) -> dict:
    """Return the environment after `. install/setup.sh`, from one where ROS knew no package."""
    clean = {key: value for key, value in os.environ.items()
             if key not in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH')}
    result = subprocess.run(['sh', '-c', '. "$0/setup.sh" && env -0', str(install_base)],
                            capture_output=True, text=True, timeout=60, env=clean)
    assert result.returncode == 0, result.stderr
    return dict(line.split('=', 1) for line in result.stdout.split('\0') if '=' in line)


def test_a_sourced_install_finds_the_package_as_ros2_run_and_ros2_launch_do(
        install_tree, monkeypatch):
    """ros2 run looks the package up on AMENT_PREFIX_PATH, then lists lib/<package>/."""
    environment = _sourced_environment(install_tree.parent)
    assert str(install_tree) in environment.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    monkeypatch.setenv('AMENT_PREFIX_PATH', environment['AMENT_PREFIX_PATH'])
    prefix = Path(get_package_prefix('wmr_control'))
    assert prefix == install_tree
    executables = {path.name for path in (prefix / 'lib' / 'wmr_control').iterdir()
                   if path.is_file() and os.access(path, os.X_OK)}
    assert set(_console_scripts()) <= executables
    share = Path(get_package_share_directory('wmr_control'))
    assert (share / 'launch' / 'sim.launch.xml').is_file()
    # What ros2 run then executes finds the package's code on the sourced PYTHONPATH alone.
    result = subprocess.run([str(prefix / 'lib' / 'wmr_control' / 'study'), '--help'],
                            capture_output=True, text=True, timeout=120, env=environment)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout


# Third-party imports and the rosdep key of package.xml that brings each.
IMPORT_KEYS = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'serial': 'python3-serial',
               'matplotlib': 'python3-matplotlib', 'mcap': 'mcap-ros2-support',
               'mcap_ros2': 'mcap-ros2-support', 'cobs': 'python-cobs-pip',
               'foxglove': 'python3-foxglove-sdk-pip', 'numba': 'python3-numba-pip',
               'zstandard': 'mcap-ros2-support'}   # mcap's own dependency, its compression


def _depends(kind: str):
    """Read package.xml's dependencies of one kind as colcon-ros and rosdep read them."""
    package = parse_package(str(REPO / 'package.xml'))
    return {dependency.name for dependency in getattr(package, f'{kind}s')}


def test_package_xml_is_xml_and_a_format_3_manifest_colcon_and_rosdep_read():
    """A manifest that is not well-formed makes colcon build a plain Python package."""
    minidom.parse(str(REPO / 'package.xml'))      # raises on e.g. two hyphens in a comment
    package = parse_package(str(REPO / 'package.xml'))
    assert package.name == 'wmr_control' and package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    warnings = []
    package.validate(warnings=warnings)                # raises InvalidPackage on an error
    assert not warnings, warnings


def test_colcon_lists_the_package_as_ament_python(install_tree):
    colcon = Path(sys.executable).with_name('colcon')
    source = install_tree.parents[1] / 'src'
    result = subprocess.run([str(colcon), 'list', '--base-paths', str(source)],
                            capture_output=True, text=True, timeout=120,
                            env=dict(os.environ, PATH=f'{colcon.parent}:{os.environ["PATH"]}'))
    assert result.returncode == 0, result.stderr
    fields = result.stdout.strip().split('\t')
    assert fields[0] == 'wmr_control' and fields[-1] == '(ros.ament_python)', result.stdout


def test_package_xml_names_every_import_of_the_installed_code():
    depends = _depends('exec_depend')
    standard = set(sys.stdlib_module_names) | {'wmr_control', 'wmr_sim'}
    imported = set()
    for folder in ('wmr_control', 'wmr_sim'):
        for path in (REPO / folder).rglob('*.py'):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported |= {alias.name.split('.')[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    imported.add(node.module.split('.')[0])
    for name in sorted(imported - standard):
        # A ROS package's own name is its key.
        assert IMPORT_KEYS.get(name, name) in depends, f'package.xml: no exec_depend for {name}'


def test_every_rosdep_key_is_documented_and_the_pip_only_one_has_a_rule():
    """`rosdep install --from-paths . --simulate` resolves what INTERFACES.md lists."""
    text = (REPO / 'docs' / 'INTERFACES.md').read_text()
    section = text.split('### Installing with rosdep', 1)[1].split('\n#', 1)[0]
    documented = {}
    for row in re.findall(r'^\| `([\w-]+)` \| (\w+) \|', section, flags=re.M):
        documented[row[0]] = row[1]
    keys = _depends('exec_depend') | _depends('test_depend')
    assert set(documented) == keys, set(documented) ^ keys
    rules = yaml.safe_load((REPO / 'rosdep' / 'wmr_control.yaml').read_text())
    for key, where in documented.items():
        assert where in ('ros', 'rosdistro', 'local'), (key, where)
        if where == 'local':      # no rosdistro key: the package's own rule, by pip
            assert set(rules[key]) >= {'debian', 'ubuntu'}
            for platform in ('debian', 'ubuntu'):
                assert rules[key][platform]['pip']['packages'], key
    assert set(rules) == {key for key, where in documented.items() if where == 'local'}


def test_installed_study_runs(install_tree, tmp_path):
    site = next((install_tree / 'lib').glob('python3*/site-packages'))
    result = subprocess.run(
        [sys.executable, str(install_tree / 'lib' / 'wmr_control' / 'study'), 'run',
         '--trajectory', 'circle', '--duration', '25', '--quiet'],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(site)))
    assert result.returncode == 0, result.stderr
    assert 'rms_position_error_m' in result.stdout


def test_code_follows_ament_flake8_settings():
    result = subprocess.run([sys.executable, '-m', 'flake8', 'wmr_control', 'wmr_sim', 'test',
                             'bench', 'tools', 'setup.py'], cwd=REPO, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr


NODE_MODULES = ('wmr_control.nodes.dynamic_controller', 'wmr_control.nodes.kinematic_controller',
                'wmr_control.nodes.trajectory_publisher', 'wmr_sim.sim_plant',
                'wmr_control.nodes.serial_bridge', 'wmr_control.nodes.recorder',
                'wmr_control.nodes.viewer', 'wmr_control.cli.tracker')


@pytest.mark.parametrize('module', NODE_MODULES)
def test_every_declared_parameter_is_in_the_interfaces_table(module):
    """A parameter a user can set is one INTERFACES.md's Parameters table names."""
    import importlib
    import re
    table = (REPO / 'docs' / 'INTERFACES.md').read_text().split('## Parameters', 1)[1]
    documented = set(re.findall(r'^\|([^|]*)\|', table, flags=re.MULTILINE))
    names = {name for cell in documented for name in re.findall(r'`([^`]+)`', cell)}
    loaded = importlib.import_module(module)
    declared = {spec.name for value in vars(loaded).values() if isinstance(value, list)
                for spec in value if hasattr(spec, 'descriptor')}
    assert declared and not declared - names, sorted(declared - names)


def _imports_of_the_package():
    """Map each module of the package to the package's modules it imports, anywhere in it."""
    modules = {}
    for folder in ('wmr_control', 'wmr_sim'):
        for path in sorted((REPO / folder).rglob('*.py')):
            parts = path.relative_to(REPO).with_suffix('').parts
            name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
            imported = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported |= {alias.name for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    imported |= {node.module} | {f'{node.module}.{alias.name}'
                                                 for alias in node.names}
            modules[name] = imported
    return {name: {other for other in imported if other in modules and other != name}
            for name, imported in modules.items()}


def test_no_two_modules_import_each_other_even_inside_a_function():
    """A circle (trajectories <-> path_timing was one) breaks on the first top-level import."""
    graph = _imports_of_the_package()
    assert 'wmr_control.core.path_timing' in graph['wmr_control.core.trajectory_catalog']
    finished, path = set(), []

    def circle_from(module):
        path.append(module)
        for other in sorted(graph[module]):
            if other in path:
                return path[path.index(other):] + [other]
            if other not in finished:
                found = circle_from(other)
                if found:
                    return found
        finished.add(path.pop())
        return None

    for module in sorted(graph):
        if module not in finished:
            circle = circle_from(module)
            assert circle is None, ' -> '.join(circle)
