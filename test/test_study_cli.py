"""The `study` command line: run, compare, and its errors."""

import json
import subprocess
import sys

import pytest

from wmr_control.cli import study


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
        [sys.executable, '-m', 'wmr_control.cli.study', 'compare', '--trajectory', 'figure8',
         '--duration', '25', '--settle-time', '10', '--out', str(out)],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / 'metrics.json').read_text())
    assert set(summary['runs']) == {'a', 'b', 'c', 'd'}
    assert len(summary['conditions']) >= 5
    report = (out / 'report.md').read_text()
    assert '| RMS position error, steady [m] |' in report and 'weak motor' in report
    assert '| peak wheel torque, delivered [N m] |' in report
    for name in ('path.png', 'errors.png', 'velocities.png', 'torques.png'):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert f'![{name}]({name})' in report
    assert '100%' in result.stderr


def test_seed_and_encoder_noise_change_the_run_and_a_negative_start_pose_is_taken(tmp_path):
    def rms(*extra):
        out = tmp_path / 'run.json'
        assert study.main(['run', '--trajectory', 'figure8', '--duration', '15', '--quiet',
                           '--settle-time', '5', '--json', str(out), *extra]) == 0
        return json.loads(out.read_text())['metrics']['rms_position_error_m']
    noisy = ['--measurement', 'encoders', '--encoder-noise', '0.005']
    assert rms(*noisy, '--seed', '1') != rms(*noisy, '--seed', '2')
    assert rms(*noisy, '--seed', '1') == rms(*noisy, '--seed', '1')
    assert rms(*noisy, '--seed', '1') != rms('--measurement', 'encoders', '--seed', '1')
    assert rms('--start-pose', '-3,-3,-1.5') != rms()


def test_the_settle_time_is_derived_unless_given_and_reported():
    from wmr_control.core.trajectory_catalog import make_trajectory
    from wmr_sim.closed_loop import LoopConfig, simulate
    loop = LoopConfig(config='c', duration_s=60.0)
    metrics = simulate(make_trajectory('square'), loop).metrics()
    assert metrics['settle_time_derived'] and 10.0 < metrics['settle_time_s'] < 50.0
    assert metrics['transient_max_position_error_m'] == pytest.approx(1.0, rel=0.01)
    assert metrics['rms_position_error_m'] < metrics['whole_rms_position_error_m']
    # The motors deliver far less than the take-off asks: delivered torque is reported.
    assert metrics['peak_torque_Nm'] < 0.5 * metrics['commanded_peak_torque_Nm']
    assert metrics['saturation_intervals_s'][0][0] < 2.0


@pytest.mark.parametrize('argv, message', [
    (['run', '--trajectory', 'spiral'], 'unknown trajectory'),
    (['run', '--trajectory', 'square', '--rate', '0'], 'LoopConfig.rate_hz must be in'),
    (['run', '--trajectory', 'square', '--start-pose', '1,2'], 'three finite numbers'),
    (['run', '--trajectory', 'csv:/nonexistent.csv'], 'cannot read waypoint file'),
    (['run', '--trajectory', 'square', '--duration', '5', '--settle-time', '20'],
     'not before the end of the run'),
    (['run', '--trajectory', 'square', '--encoder-noise', '0.01'], '--measurement encoders'),
    # Under a file (this one): refused before the run, not after it.
    (['run', '--trajectory', 'square', '--json', f'{__file__}/x.json'], 'cannot write'),
    (['compare', '--trajectory', 'square', '--out', f'{__file__}/out'], 'cannot write'),
])
def test_bad_arguments_exit_2_with_a_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        study.main(argv + ['--quiet'])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_the_committed_study_tables_are_what_study_report_gives(tmp_path):
    """docs/STUDY.md's generated blocks equal a fresh run: no figure in them can go stale."""
    from pathlib import Path
    doc = Path(__file__).resolve().parents[1] / 'docs' / 'STUDY.md'
    committed = doc.read_text(encoding='utf-8')
    copy = tmp_path / 'STUDY.md'
    copy.write_text(committed, encoding='utf-8')
    assert study.main(['report', '--doc', str(copy), '--quiet']) == 0
    fresh = copy.read_text(encoding='utf-8')
    assert fresh == committed, 'docs/STUDY.md is stale: run `.venv/bin/study report`'
    for name in ('square', 'figure8', 'hidden'):
        assert f'<!-- study report: {name} -->\n|' in committed
    # The names the report checks before it runs are the blocks it writes.
    import re
    assert re.findall(r'<!-- study report: ([\w-]+) -->', committed) == list(
        study.REPORT_BLOCK_NAMES)


def test_study_report_refuses_a_document_without_its_markers(tmp_path, capsys, monkeypatch):
    doc = tmp_path / 'doc.md'
    doc.write_text('# nothing to fill\n')

    def study_run(quiet):
        raise AssertionError('the study ran before the document was checked')
    monkeypatch.setattr(study, 'report_blocks', study_run)   # told at once, not minutes later
    with pytest.raises(SystemExit) as exit_info:
        study.main(['report', '--doc', str(doc), '--quiet'])
    assert exit_info.value.code == 2
    assert 'add the markers' in capsys.readouterr().err


def test_on_encoder_odometry_the_study_reports_what_the_controller_saw_and_the_truth(tmp_path):
    from wmr_control.cli.report import metrics_table

    def metrics(*extra):
        out = tmp_path / 'run.json'
        assert study.main(['run', '--trajectory', 'figure8', '--duration', '15', '--quiet',
                           '--settle-time', '5', '--json', str(out), *extra]) == 0
        return json.loads(out.read_text())['metrics']
    counted = metrics('--measurement', 'encoders', '--encoder-noise', '0.005')
    truth = metrics()
    # As the tracker names them: the odometry's error, and the true pose's beside it.
    assert counted['true_rms_position_error_m'] != counted['rms_position_error_m']
    assert counted['true_max_position_error_m'] > 0.0
    assert not any(key.startswith('true_') for key in truth)
    table = metrics_table({'encoders': counted, 'truth': truth})
    assert '| RMS position error, steady, true pose [m] |' in table
    assert 'true pose' not in metrics_table({'truth': truth})
