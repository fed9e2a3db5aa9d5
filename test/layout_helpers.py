"""config/foxglove_layout.json as the Foxglove app reads it: panels, message paths, stamps."""

import json
from pathlib import Path
import re
from typing import Any, Dict, List, Tuple

LAYOUT = Path(__file__).resolve().parents[1] / 'config' / 'foxglove_layout.json'

#: The app's panel types as its layouts name them ("<type>!<id>"), for the panels the
#: foxglove-sdk's layout model has (foxglove.layouts: ThreeDeePanel is "3D" in a layout file,
#: DiagnosticsSummaryPanel "DiagnosticSummary", PlotPanel "Plot", ...).
APP_PANEL_TYPES = {
    '3D': 'ThreeDeePanel', 'Plot': 'PlotPanel', 'DiagnosticSummary': 'DiagnosticsSummaryPanel',
    'DiagnosticStatusPanel': 'DiagnosticsDetailPanel', 'RawMessages': 'RawMessagesPanel',
    'Image': 'ImagePanel', 'Map': 'MapPanel', 'Indicator': 'IndicatorPanel',
    'Gauge': 'GaugePanel', 'Teleop': 'TeleopPanel', 'Publish': 'PublishPanel',
    'StateTransitions': 'StateTransitionsPanel', 'Table': 'TablePanel',
    'Parameters': 'ParametersPanel', 'TopicGraph': 'TopicGraphPanel',
}

TIMESTAMP_METHODS = {'receiveTime', 'publishTime', 'headerStamp', 'customField'}


def load() -> Dict:
    """Give the layout file, parsed."""
    return json.loads(LAYOUT.read_text())


def panel_types(layout: Dict) -> Dict[str, str]:
    """Give {panel id: its type} (the part of the id before '!')."""
    return {panel_id: panel_id.split('!', 1)[0] for panel_id in layout['configById']}


def series(layout: Dict) -> List[Tuple[str, str, List[Any], str]]:
    """Give every plotted series: (panel id, topic, field path, timestamp method).

    A message path '/odom.pose.pose.position.y' is topic '/odom' and fields ['pose',
    'pose', 'position', 'y']; 'effort[1]' is the field 'effort', then index 1.
    """
    found = []
    for panel_id, config in layout['configById'].items():
        for path in config.get('paths', []):
            topic, _, rest = path['value'].partition('.')
            fields: List[Any] = []
            for part in rest.split('.'):
                match = re.fullmatch(r'(\w+)((?:\[\d+\])*)', part)
                assert match, f'{panel_id}: cannot read the message path {path["value"]}'
                fields.append(match.group(1))
                fields += [int(index) for index in re.findall(r'\[(\d+)\]', match.group(2))]
            found.append((panel_id, topic, fields, path.get('timestampMethod', 'receiveTime')))
    return found


def resolve(message: Any, fields: List[Any]) -> Any:
    """Follow a field path into a decoded ROS message or a JSON object (KeyError if absent)."""
    value = message
    for field in fields:
        if isinstance(field, int):
            value = value[field]
        elif isinstance(value, dict):
            value = value[field]
        elif hasattr(value, field):
            value = getattr(value, field)
        else:
            raise KeyError(field)
    return value
