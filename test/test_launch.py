"""The launch files: parsed here (launch itself is not installable from the registries).

Every node's executable is installed by setup.py, every parameter it is given is declared by
that node with the same type, every key of the params file's section for it is its own; and
the simulated pipeline, started as the launch file says (one process per node), tracks.
"""

import math
from pathlib import Path
import re
import signal
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from geometry_msgs.msg import Vector3Stamped
import pytest
import yaml

from ros_helpers import Collector, RosHarness
from wmr_control import dynamic_controller, kinematic_controller, serial_bridge
from wmr_control import trajectory_publisher
from wmr_control.tracker import load_params_file
from wmr_sim import sim_plant

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((REPO / 'launch').glob('*.launch.xml'))
SPECS = {
    'trajectory_publisher': trajectory_publisher.SPECS,
    'kinematic_controller': kinematic_controller.SPECS,
    'dynamic_controller': dynamic_controller.SPECS + dynamic_controller.STARTUP_SPECS,
    'sim_plant': sim_plant.SPECS,
    'serial_bridge': serial_bridge.SPECS,
}


def console_scripts():
    """Give {executable: 'module:function'} as setup.py installs them."""
    text = (REPO / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = ([\w.]+:\w+)'", text))


def launch_nodes(path: Path, **arguments):
    """Give each <node> of a launch file: exec, name, {param: value}, [params files]."""
    root = ElementTree.parse(path).getroot()
    values = {arg.get('name'): arg.get('default') for arg in root.iter('arg')}
    values.update(arguments)

    def substitute(text):
        text = re.sub(r'\$\(var (\w+)\)', lambda match: values[match.group(1)], text)
        return text.replace('$(find-pkg-share wmr_control)', str(REPO))   # the source tree
    nodes = []
    for node in root.iter('node'):
        params, files = {}, []
        for param in node.iter('param'):
            if param.get('from') is not None:
                files.append(substitute(param.get('from')))
            else:
                params[param.get('name')] = yaml.safe_load(substitute(param.get('value')))
        nodes.append({'pkg': node.get('pkg'), 'exec': node.get('exec'), 'name': node.get('name'),
                      'params': params, 'files': files})
    return nodes


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda path: path.name)
def test_a_launch_file_starts_installed_nodes_with_parameters_they_declare(path):
    scripts = console_scripts()
    setup = (REPO / 'setup.py').read_text()
    assert "'/launch', glob('launch/*.launch.xml')" in setup     # installed to share/
    nodes = launch_nodes(path)
    assert nodes
    for node in nodes:
        assert node['pkg'] == 'wmr_control' and node['exec'] in scripts, node['exec']
        specs = {spec.name: spec for spec in SPECS[node['exec']]}
        for name, value in node['params'].items():
            if name == 'use_sim_time':
                assert node['exec'] != 'sim_plant'   # it is the clock: it refuses sim time
                assert isinstance(value, bool)
                continue
            assert name in specs, f'{path.name}: {node["exec"]} has no parameter {name!r}'
            # rclpy refuses an integer for a double: the launch value has the declared type.
            assert type(value) is type(specs[name].default), (name, value)
            if specs[name].choices:
                assert value in specs[name].choices, (name, value)
        for file in node['files']:
            sections = load_params_file(file)
            for key in sections.get(node['name'], {}):
                assert key in specs, f'{file}: {node["name"]} has no parameter {key!r}'


def test_the_simulated_pipeline_runs_as_its_launch_file_says_and_tracks(ros_domain):
    """One process per <node>, with its params file, parameters and name, as ros2 launch would."""
    scripts = console_scripts()
    ros = RosHarness(ros_domain)
    errors = Collector(ros.node('observer'), Vector3Stamped, 'tracking_error', 1000)
    processes = []
    for node in launch_nodes(REPO / 'launch' / 'sim.launch.xml', real_time_factor='0.0'):
        module = scripts[node['exec']].split(':')[0]
        command = [sys.executable, '-m', module, '--ros-args', '-r', f'__node:={node["name"]}']
        for file in node['files']:
            command += ['--params-file', file]
        for name, value in node['params'].items():
            shown = str(value).lower() if isinstance(value, bool) else repr(value)
            command += ['-p', f'{name}:={shown.strip(chr(39))}']
        processes.append(subprocess.Popen(command, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
    try:
        def reached(seconds):
            return errors.messages and errors.last.header.stamp.sec >= seconds
        assert ros.spin_until(lambda: reached(8), timeout_s=90.0), \
            [process.poll() for process in processes]
        last = errors.last.vector
        assert math.hypot(last.x, last.y) < 0.005
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        results = [process.communicate(timeout=20) + (process.returncode,)
                   for process in processes]
        ros.close()
    for out, err, code in results:
        assert code == 0, err[-2000:]
