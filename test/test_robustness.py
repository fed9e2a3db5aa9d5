"""`study robustness`: the sweeps run, write their report, and show what they should."""

import json

import numpy as np
import pytest

from wmr_control.cli import study
from wmr_control.cli.robustness import bootstrap_interval, FACTORS, sweep_values


def test_robustness_sweeps_write_tables_and_figures(tmp_path):
    out = tmp_path / 'robustness'
    assert study.main(['robustness', '--out', str(out), '--samples', '2', '--duration', '20',
                       '--settle-time', '10', '--trajectory', 'figure8', 'square',
                       '--factors', 'mass', 'rate', 'delay', 'k_t', 'jitter',
                       '--monte-carlo', '4']) == 0
    summary = json.loads((out / 'robustness.json').read_text())
    assert set(summary['sweeps']) == {'figure8', 'square'}
    sweeps = summary['sweeps']['figure8']
    assert set(sweeps) == {'mass', 'rate', 'delay', 'k_t', 'jitter'}
    assert sweeps['delay']['values'] == [0.0, 1.0, 2.0, 3.0]
    report = (out / 'report.md').read_text()
    for trajectory in ('figure8', 'square'):
        for name in sweeps:
            assert (out / f'robustness_{trajectory}_{name}.png').read_bytes()[:4] == b'\x89PNG'
    assert 'torque constant k_t / nominal (k_e nominal)' in report
    mass = sweeps['mass']['results']
    # A 50 % heavier robot: the identified model tracks at least as well as the nominal one.
    assert mass['c_identified']['rms_position_error_m'][-1] <= mass['c'][
        'rms_position_error_m'][-1]
    rate = sweeps['rate']['results']['c']['rms_position_error_m']
    assert rate[0] > rate[-1]  # 10 Hz control tracks worse than 200 Hz
    delay = sweeps['delay']['results']['c']['rms_position_error_m']
    assert delay[0] < delay[-1]
    monte_carlo = summary['monte_carlo']
    # Every controller on the same draws, with intervals around each statistic.
    assert [len(monte_carlo['rms_position_error_m'][c])
            for c in ('b', 'c', 'c_identified', 'd')] == [4, 4, 4, 4]
    for controller, stats in monte_carlo['summary'].items():
        value, low, high = stats['median']
        assert low <= value <= high
    assert (out / 'robustness_monte_carlo.png').is_file() and 'Monte Carlo' in report


def test_k_t_and_k_e_move_apart_and_every_factor_changes_the_plant():
    assert FACTORS['k_t'][2](1.1)['motor'].back_emf_constant_V_s_per_rad == pytest.approx(
        0.01104)
    assert FACTORS['k_e'][2](1.1)['motor'].torque_constant_N_m_per_A == pytest.approx(0.01104)
    for name in FACTORS:
        low, high = FACTORS[name][1]
        assert FACTORS[name][2](low) != FACTORS[name][2](high), name
    assert sweep_values('delay', 5) == [0.0, 1.0, 2.0, 3.0]


def test_the_bootstrap_interval_holds_the_median_of_a_known_population(rng):
    values = rng.normal(1.0, 0.1, 200)
    median, low, high = bootstrap_interval(values, np.median)
    assert low < 1.0 < high and low < median < high and high - low < 0.1


@pytest.mark.parametrize('k_x, delay_steps, rocks', [
    (10.0, 10, False), (10.0, 12, True), (5.0, 15, False), (5.0, 25, True)],
    ids=['default, 100 ms: at rest', 'default, 120 ms: rocking', 'k_x 5, 150 ms: at rest',
         'k_x 5, 250 ms: rocking'])
def test_the_loop_comes_to_rest_under_the_delay_the_readme_states_and_rocks_past_it(
        k_x, delay_steps, rocks):
    """The host's deadline the README states: how late a command may act after its sample.

    Configuration c at 100 Hz (the other gains the defaults) on calibrate's 0.5 m UMBmark
    square, 4 s past its end, the wheel command applied ``delay_steps`` periods after it was
    computed (a host late by as much). A suite run through the firmware on a loaded host,
    its odometry answered 90 to 290 ms late, rocked the robot 0.2 m where it should have
    stood. Half the default k_x doubles the delay it stands.
    """
    from wmr_control.core.kanayama import KanayamaGains
    from wmr_control.core.trajectory_catalog import make_trajectory
    from wmr_sim.closed_loop import LoopConfig, simulate
    square = make_trajectory('umbmark_cw:0.5')
    log = simulate(square, LoopConfig(config='c', command_delay_steps=delay_steps,
                                      kanayama=KanayamaGains(k_x_1_s=k_x),
                                      duration_s=square.duration_s + 4.0))
    at_the_end = np.hypot(log.column('e_x'), log.column('e_y'))[-200:]     # its last 2 s
    rms = float(np.sqrt(np.mean(np.square(at_the_end))))
    if rocks:
        assert rms > 0.01, rms            # measured 24 mm (default) and 108 mm (k_x 5)
    else:
        assert rms < 1e-4, rms            # at rest on its end
