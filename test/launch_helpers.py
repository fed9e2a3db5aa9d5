"""What `ros2 launch` would run for a launch file of ours, emulated (launch is no wheel).

launch_ros (jazzy) turns a ``<node>`` into one command line: the executable, ``--ros-args``,
``-r __node:=NAME``, ``-r __ns:=NS`` when the node has a namespace attribute (``''`` gives
``/``), then each ``<param>`` in order (``from``: ``--params-file FILE``; ``name``/``value``:
a temporary params file of its own, keyed by the node's full name when name and namespace
are both given, else by ``/**``), then ``-r FROM:=TO`` for each ``<remap>``. A value is
read as YAML (an empty one stays an empty string) and must come out a bool, int, float or
string. This module does the same, so the tests start nodes with exactly those arguments.
"""

from pathlib import Path
import re
import sys
from typing import Any, Dict, List, Optional
import xml.etree.ElementTree as ElementTree

import yaml

REPO = Path(__file__).resolve().parents[1]


def launch_value(text: str) -> Any:
    """Give a ``<param value>`` as launch_ros types it (YAML rules; '' stays '')."""
    if not text:
        return ''
    value = yaml.safe_load(text)
    if not isinstance(value, (bool, int, float, str)):
        raise ValueError(f'launch_ros refuses the value {text!r} (a {type(value).__name__})')
    return value


def launch_arguments(path: Path) -> Dict[str, Dict[str, Optional[str]]]:
    """Give {name: {'default': ..., 'description': ...}} of a launch file's ``<arg>``s."""
    root = ElementTree.parse(path).getroot()
    return {arg.get('name'): {'default': arg.get('default'),
                              'description': arg.get('description')}
            for arg in root.iter('arg')}


def launch_nodes(path: Path, **arguments: str) -> List[Dict[str, Any]]:
    """Give each ``<node>``: exec, name, namespace, params [(kind, value)], remaps [(a, b)].

    ``arguments`` are the ``name:=value`` given to ``ros2 launch`` (strings, as typed).
    """
    root = ElementTree.parse(path).getroot()
    declared = launch_arguments(path)
    unknown = set(arguments) - set(declared)
    if unknown:
        raise ValueError(f'{path.name} has no argument {sorted(unknown)}')
    values = {name: spec['default'] for name, spec in declared.items()}
    values.update(arguments)

    def substitute(text: Optional[str]) -> Optional[str]:
        if text is None:
            return None
        text = re.sub(r'\$\(var (\w+)\)', lambda match: values[match.group(1)], text)
        return text.replace('$(find-pkg-share wmr_control)', str(REPO))   # the source tree
    nodes = []
    for node in root.iter('node'):
        params = []
        for param in node.findall('param'):
            if param.get('from') is not None:
                params.append(('file', substitute(param.get('from'))))
            else:
                params.append(('value', (param.get('name'),
                                         launch_value(substitute(param.get('value'))))))
        remaps = [(substitute(remap.get('from')), substitute(remap.get('to')))
                  for remap in node.findall('remap')]
        nodes.append({'pkg': node.get('pkg'), 'exec': node.get('exec'),
                      'name': substitute(node.get('name')),
                      'namespace': substitute(node.get('namespace')),
                      'params': params, 'remaps': remaps})
    return nodes


def full_namespace(namespace: Optional[str]) -> Optional[str]:
    """Give the node's namespace as launch_ros makes it absolute (None: not given)."""
    if namespace is None:
        return None
    namespace = namespace.rstrip('/') if namespace != '/' else namespace
    return namespace if namespace.startswith('/') else '/' + namespace


def ros_arguments(node: Dict[str, Any], folder: Path) -> List[str]:
    """Give the ``--ros-args ...`` that launch_ros passes the node (temporary files in folder)."""
    arguments = ['--ros-args', '-r', f'__node:={node["name"]}']
    namespace = full_namespace(node['namespace'])
    if namespace is not None:
        arguments += ['-r', f'__ns:={namespace}']
    # Keyed by the full name only when both name and namespace are given (launch_ros's
    # is_node_name_fully_specified); a node's own section wins over /** in rcl.
    key = '/**' if namespace is None else (
        f'{namespace.rstrip("/")}/{node["name"]}')
    for index, (kind, value) in enumerate(node['params']):
        if kind == 'file':
            arguments += ['--params-file', value]
            continue
        name, typed = value
        file = folder / f'launch_params_{node["name"]}_{index}.yaml'
        file.write_text(yaml.dump({key: {'ros__parameters': {name: typed}}},
                                  default_flow_style=False), encoding='utf-8')
        arguments += ['--params-file', str(file)]
    for source, target in node['remaps']:
        arguments += ['-r', f'{source}:={target}']
    return arguments


def console_scripts() -> Dict[str, str]:
    """Give {executable: 'module:function'} as setup.py installs them."""
    text = (REPO / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = ([\w.]+:\w+)'", text))


def node_command(node: Dict[str, Any], folder: Path) -> List[str]:
    """Give the command line that runs ``node`` as `ros2 launch` does (python -m its module)."""
    module = console_scripts()[node['exec']].split(':')[0]
    return [sys.executable, '-m', module] + ros_arguments(node, folder)
