"""The `study` command line: run, compare, and its errors."""

import json
import subprocess
import sys

import pytest

from wmr_control import study


def test_run_writes_config_and_metrics(tmp_path, capsys):
    out = tmp_path / 'run.json'
    assert study.main(['run', '--trajectory', 'figure8', '--config', 'b', '--duration', '20',
                       '--settle-time', '10', '--tracked-point', 'C', '--json', str(out),
                       '--quiet']) == 0
    record = json.loads(out.read_text())
    for key in ('rms_position_error_m', 'max_position_error_m', 'convergence_time_s',
                'rms_heading_error_rad', 'iae_position_m_s', 'control_effort_N2m2s',
                'peak_torque_Nm', 'saturation_fraction'):
        assert key in record['metrics']
    config = record['config']
    assert (config['config'], config['tracked_point'], config['trajectory']) == ('b', 'C',
                                                                                 'figure8')
    assert config['settle_time_s'] == 10.0 and config['duration_s'] == pytest.approx(20.0)
    assert 'rms_position_error_m' in capsys.readouterr().out


def test_rerunning_from_the_recorded_config_gives_the_same_metrics(tmp_path):
    first = tmp_path / 'first.json'
    study.main(['run', '--trajectory', 'square', '--duration', '30', '--json', str(first),
                '--quiet', '--measurement', 'encoders', '--seed', '5'])
    config = json.loads(first.read_text())['config']
    second = tmp_path / 'second.json'
    study.main(['run', '--trajectory', config['trajectory'], '--config', config['config'],
                '--duration', str(config['duration_s']), '--seed', str(config['seed']),
                '--measurement', config['measurement'], '--json', str(second), '--quiet'])
    assert json.loads(first.read_text())['metrics'] == json.loads(second.read_text())['metrics']


def test_compare_writes_metrics_report_and_figures(tmp_path):
    out = tmp_path / 'cmp'
    result = subprocess.run(
        [sys.executable, '-m', 'wmr_control.study', 'compare', '--trajectory', 'figure8',
         '--duration', '25', '--settle-time', '10', '--out', str(out)],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'metrics.json').read_text())
    assert set(summary['runs']) == {'a', 'b', 'c'}
    assert len(summary['conditions']) >= 5
    report = (out / 'report.md').read_text()
    assert '| RMS position error [m] |' in report and 'weak motor' in report
    for name in ('path.png', 'errors.png', 'velocities.png', 'torques.png'):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert f'![{name}]({name})' in report
    assert '100%' in result.stderr


@pytest.mark.parametrize('argv, message', [
    (['run', '--trajectory', 'spiral'], 'unknown trajectory'),
    (['run', '--trajectory', 'square', '--rate', '0'], 'LoopConfig.rate_hz must be in'),
    (['run', '--trajectory', 'square', '--start-pose', '1,2'], 'three finite numbers'),
    (['run', '--trajectory', 'csv:/nonexistent.csv'], 'cannot read waypoint file'),
])
def test_bad_arguments_exit_2_with_a_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        study.main(argv + ['--quiet'])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
