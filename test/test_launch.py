"""The launch files and the documented `ros2 run` lines, as launch_ros and rcl take them.

launch is no wheel, so test/launch_helpers.py builds each node's command line the way
launch_ros (jazzy) does: params files, then each <param> in a temporary file of its own,
keyed by the node's full name. Nodes are started with exactly those arguments, in-process
(one fresh context each: rcl resolves parameters alike in a process of its own) and, for
the simulated pipeline, as processes.
"""

import math
from pathlib import Path
import shlex
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import Vector3Stamped
import pytest
import yaml

from launch_helpers import (console_scripts, full_namespace, launch_arguments, launch_nodes,
                            node_command, ros_arguments)
from ros_helpers import Collector, interrupt, RosHarness
from wmr_control.cli.pipeline import load_params_file
from wmr_control.core.trajectory_catalog import TRAJECTORY_NAMES
from wmr_control.nodes import dynamic_controller, kinematic_controller, path_to_trajectory
from wmr_control.nodes import serial_bridge
from wmr_control.nodes import trajectory_publisher
from wmr_control.ros.runtime import init_context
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
NODE_CLASSES = {
    'trajectory_publisher': trajectory_publisher.TrajectoryPublisher,
    'kinematic_controller': kinematic_controller.KinematicController,
    'dynamic_controller': dynamic_controller.DynamicController,
    'sim_plant': sim_plant.SimPlant,
    'serial_bridge': serial_bridge.SerialBridge,
    'path_to_trajectory': path_to_trajectory.PathToTrajectory,
}


def start_node(executable: str, arguments, domain: int):
    """Construct the node in a fresh context given ``arguments`` (its --ros-args)."""
    context = init_context(['node'] + list(arguments), domain_id=domain)
    return context, NODE_CLASSES[executable](context=context)


def close_node(context, node) -> None:
    """Stop (as run_node does), destroy, shut down."""
    stop = getattr(node, 'stop', None)
    if callable(stop):
        stop()
    node.destroy_node()
    context.try_shutdown()


def users_params_file(folder: Path) -> Path:
    """Write a user's params file: another robot, and node sections for launch arguments.

    The sections come in both spellings a user may write (``name`` and ``/**/name``).
    """
    path = folder / 'my_robot.yaml'
    path.write_text(yaml.safe_dump({
        '/**': {'ros__parameters': {'robot': {'mass': 7.5, 'wheel_radius': 0.04,
                                              'com_offset': 0.07}}},
        'trajectory_publisher': {'ros__parameters': {'trajectory': 'circle'}},
        '/**/dynamic_controller': {'ros__parameters': {'mode': 'inversion'}},
        '/**/sim_plant': {'ros__parameters': {'real_time_factor': 3.0, 'start.x': 9.0}},
        'serial_bridge': {'ros__parameters': {'port': '/dev/ttyS9'}},
    }), encoding='utf-8')
    return path


# A value other than the default for every launch argument (the file path filled in later).
NON_DEFAULT = {'trajectory': 'square', 'mode': 'adaptive', 'real_time_factor': '0.0',
               'lockstep': 'false', 'start_x': '0.25', 'start_y': '-0.5',
               'start_theta': '1.5', 'namespace': 'robot1', 'frame_prefix': 'robot1/',
               'port': '/dev/ttyUSB0', 'params_file': None}


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda path: path.name)
def test_a_launch_file_starts_installed_nodes_with_parameters_they_declare(path):
    scripts = console_scripts()
    setup = (REPO / 'setup.py').read_text()
    assert "'/launch', glob('launch/*.launch.xml')" in setup     # installed to share/
    nodes = launch_nodes(path)
    assert nodes
    for node in nodes:
        assert node['pkg'] == 'wmr_control' and node['exec'] in scripts, node['exec']
        # Name and namespace given: launch_ros keys its parameters by the full name.
        assert node['name'] and node['namespace'] is not None, node['exec']
        specs = {spec.name: spec for spec in SPECS[node['exec']]}
        for kind, value in node['params']:
            if kind == 'file':
                sections = load_params_file(value)
                assert set(sections) == {'**'}, f'{value}: only /** (see the comment there)'
                for key in sections['**']:
                    assert any(key in {spec.name for spec in specs_}
                               for specs_ in SPECS.values()), key
                continue
            name, typed = value
            if name == 'use_sim_time':
                assert node['exec'] != 'sim_plant'   # it is the clock: it refuses sim time
                assert isinstance(typed, bool)
                continue
            assert name in specs, f'{path.name}: {node["exec"]} has no parameter {name!r}'
            # rclpy refuses an integer for a double: the launch value has the declared type.
            assert type(typed) is type(specs[name].default), (name, typed)
            if specs[name].choices:
                assert typed in specs[name].choices, (name, typed)


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda path: path.name)
def test_every_launch_argument_is_described_and_tested(path):
    for name, spec in launch_arguments(path).items():
        assert spec['description'], f'{path.name}: argument {name} has no description'
        assert name in NON_DEFAULT, f'{name}: give it a non-default value in this test'
    described = launch_arguments(path)['trajectory']['description']
    for name in TRAJECTORY_NAMES:          # every trajectory the publisher takes, by name
        assert name in described, f'{path.name}: the trajectory argument omits {name}'


CASES = [(path, name) for path in LAUNCH_FILES for name in launch_arguments(path)]


@pytest.mark.parametrize('path,argument', CASES,
                         ids=[f'{path.stem}-{name}' for path, name in CASES])
def test_a_launch_argument_with_a_non_default_value_takes_effect(path, argument, tmp_path,
                                                                 ros_domain):
    """Each node gets what the argument says, even against the sections of a user's file."""
    users_file = users_params_file(tmp_path)
    value = str(users_file) if argument == 'params_file' else NON_DEFAULT[argument]
    # The user's file is given in every case: its node sections must lose to the arguments.
    given = {'params_file': str(users_file), argument: value}
    default_nodes = launch_nodes(path, **{key: text for key, text in given.items()
                                          if key != argument})
    nodes = launch_nodes(path, **given)
    changed = False
    for node, default in zip(nodes, default_nodes):
        context, started = start_node(node['exec'], ros_arguments(node, tmp_path), ros_domain)
        try:
            assert started.get_namespace() == (full_namespace(node['namespace']) or '/')
            for kind, item in node['params']:
                if kind == 'value':
                    name, typed = item
                    assert started.get_parameter(name).value == typed, (node['exec'], name)
            if started.has_parameter('robot.wheel_radius'):
                assert started.get_parameter('robot.wheel_radius').value == 0.04
            if started.has_parameter('robot.com_offset'):
                assert started.get_parameter('robot.com_offset').value == 0.07
        finally:
            close_node(context, started)
        changed |= node != default
    assert changed, f'{argument}={value} changed nothing the nodes are given'


# What users type for a double: YAML makes each an integer.
INTEGERS = {'real_time_factor': '2', 'start_x': '1', 'start_y': '-1', 'start_theta': '1'}


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda path: path.name)
def test_integers_typed_for_doubles_are_taken_as_doubles(path, tmp_path, ros_domain):
    """`real_time_factor:=2` and a file's `mass: 10`: rclpy alone refuses an int for a double."""
    users_file = tmp_path / 'integers.yaml'
    users_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot': {'mass': 10}}}}),
                          encoding='utf-8')
    given = {name: text for name, text in INTEGERS.items() if name in launch_arguments(path)}
    checked = []
    for node in launch_nodes(path, params_file=str(users_file), **given):
        doubles = {spec.name for spec in SPECS[node['exec']] if isinstance(spec.default, float)}
        context, started = start_node(node['exec'], ros_arguments(node, tmp_path), ros_domain)
        try:
            for kind, item in node['params']:
                if kind == 'value' and item[0] in doubles and type(item[1]) is int:
                    value = started.get_parameter(item[0]).value
                    assert type(value) is float and value == item[1], (node['exec'], item)
                    checked.append(item[0])
            if 'robot.mass' in doubles:
                assert started.get_parameter('robot.mass').value == 10.0
                checked.append('robot.mass')
        finally:
            close_node(context, started)
    assert {'start.x', 'robot.mass'} <= set(checked), checked


def documented_ros2_run_lines():
    """Give (executable, [ros arguments]) of each `ros2 run wmr_control` line of the docs."""
    text = (REPO / 'docs' / 'INTERFACES.md').read_text()
    lines = text.replace('\\\n', ' ').splitlines()
    found = []
    for line in lines:
        words = shlex.split(line.strip()) if 'ros2 run wmr_control' in line else []
        if words[:3] == ['ros2', 'run', 'wmr_control'] and words[3] in NODE_CLASSES:
            found.append((words[3], words[4:]))
    return found


RUN_LINES = documented_ros2_run_lines()
# Another value of each parameter the documented lines set, of the same type.
OTHER_VALUE = {'use_sim_time': 'false', 'trajectory': 'circle', 'start_time': '5.0',
               'mode': 'inversion', 'real_time_factor': '2.0', 'start.x': '0.5',
               'start.y': '-1.0', 'start.theta': '0.5', 'odom_speeds': 'instant',
               'port': '/dev/ttyUSB1', 'k_x': '12.0', 'cmd_vel.link_delay': '0.02'}


@pytest.mark.parametrize('executable,arguments', RUN_LINES, ids=[line[0] for line in RUN_LINES])
def test_every_documented_ros2_run_line_takes_effect(executable, arguments, ros_domain):
    """As typed in docs/INTERFACES.md ($P the package's file), and with each -p changed."""
    shipped = str(REPO / 'config' / 'wmr_control.yaml')
    arguments = [word.replace('$P', shipped) for word in arguments]
    overrides = [arguments[index + 1] for index, word in enumerate(arguments) if word == '-p']
    assert overrides, 'the line sets nothing: nothing to check'
    variants = [arguments]
    for override in overrides:
        name = override.split(':=')[0]
        assert name in OTHER_VALUE, f'{name}: give it another value in this test'
        variants.append([f'{name}:={OTHER_VALUE[name]}' if word == override else word
                         for word in arguments])
    for variant in variants:
        context, node = start_node(executable, variant, ros_domain)
        try:
            for index, word in enumerate(variant):
                if word == '-p':
                    name, text = variant[index + 1].split(':=')
                    assert node.get_parameter(name).value == yaml.safe_load(text), variant
        finally:
            close_node(context, node)


def test_the_documented_ros2_run_lines_cover_every_simulated_node():
    assert {executable for executable, _ in RUN_LINES} >= {
        'trajectory_publisher', 'kinematic_controller', 'dynamic_controller', 'sim_plant'}


def test_the_simulated_pipeline_runs_as_its_launch_file_says_and_tracks(ros_domain, tmp_path):
    """One process per <node>, as ros2 launch would start it, namespaced, as fast as it goes."""
    ros = RosHarness(ros_domain)
    errors = Collector(ros.node('observer'), Vector3Stamped, '/robot1/tracking_error', 1000)
    processes = []
    for node in launch_nodes(REPO / 'launch' / 'sim.launch.xml', real_time_factor='0.0',
                             namespace='robot1', frame_prefix='robot1/'):
        processes.append(subprocess.Popen(node_command(node, tmp_path), stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
    try:
        def reached(seconds):
            return errors.messages and errors.last.header.stamp.sec >= seconds
        assert ros.spin_until(lambda: reached(8), timeout_s=90.0), \
            [process.poll() for process in processes]
        last = errors.last.vector
        assert math.hypot(last.x, last.y) < 0.005
        assert errors.last.header.frame_id == 'robot1/base_link'
    finally:
        results = interrupt(processes)
        ros.close()
    for _, err, code in results:
        assert code == 0, err[-2000:]


def native_stacks(pid: int) -> str:
    """Give every thread's stack of process ``pid`` as gdb prints it (tools/setup.sh has gdb)."""
    try:
        result = subprocess.run(['gdb', '-p', str(pid), '-batch', '-ex', 'thread apply all bt 30'],
                                capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f'no stacks: {error}'
    frames = [line for line in result.stdout.splitlines() if line.startswith(('#', 'Thread'))]
    return '\n'.join(frames) or f'no stacks: {result.stderr[-500:]}'


def test_every_node_exits_within_2_s_of_sigint_under_load_zero_commanded_first(ros_domain,
                                                                               tmp_path):
    """As `ros2 launch` ends: SIGINT to every process at once, both cores busy meanwhile."""
    from std_msgs.msg import Float64MultiArray
    ros = RosHarness(ros_domain)
    duties = Collector(ros.node('observer'), Float64MultiArray, 'wheel_duty', 1000)
    processes, hogs = [], []
    try:
        for node in launch_nodes(REPO / 'launch' / 'sim.launch.xml'):
            processes.append(subprocess.Popen(node_command(node, tmp_path),
                                              stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                              text=True))
        assert ros.spin_until(lambda: len(duties) > 100, 90.0), \
            ('the pipeline never drove', [process.poll() for process in processes])
        assert any(any(duty.data) for duty in duties.messages)
        # Both cores busy while it drives and while it is told to stop.
        hogs = [subprocess.Popen([sys.executable, '-c', 'import time\nend = time.time() + 30\n'
                                  'while time.time() < end: pass']) for _ in range(2)]
        ros.spin_for(2.0)
        for process in processes:
            process.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        exits = {}
        while len(exits) < len(processes) and time.monotonic() - signalled < 10.0:
            for process in processes:
                if process.pid not in exits and process.poll() is not None:
                    exits[process.pid] = time.monotonic() - signalled
            ros.executor.spin_once(timeout_sec=0.01)
        ros.spin_for(0.5)
    finally:
        # Where a process that has not ended is stuck, native frames too (seen once: in
        # rcl_node_fini, not reproduced in 250 runs since).
        stacks = {process.args[2]: native_stacks(process.pid) for process in processes
                  if process.poll() is None}
        for process in hogs + processes:
            if process.poll() is None:
                process.kill()
        outputs = [process.communicate(timeout=10) for process in processes]
        ros.close()
    slow = {process.args[2]: exits.get(process.pid) for process in processes
            if exits.get(process.pid) is None or exits[process.pid] > 2.0}
    assert not slow, (slow, stacks, [err[-1500:] for _, err in outputs])
    assert all(process.returncode == 0 for process in processes)
    assert list(duties.last.data) == [0.0, 0.0]          # the last word to the motors


def test_the_real_launch_check_says_what_it_needs_without_the_ros2_tools(tmp_path):
    """tools/ctrl_c_real_launch.py (a check by hand) names what is missing, starting nothing."""
    result = subprocess.run([sys.executable, 'tools/ctrl_c_real_launch.py', '1'], cwd=REPO,
                            capture_output=True, text=True, timeout=60,
                            env={'PATH': '/usr/bin:/bin', 'ROS2_TOOLS': str(tmp_path)})
    assert result.returncode == 2
    assert 'set ROS2_TOOLS to a folder holding venv/' in result.stderr
    assert 'Traceback' not in result.stderr
