"""`study robustness`: the sweeps run, write their report, and show what they should."""

import json

from wmr_control import study


def test_robustness_sweeps_write_tables_and_figures(tmp_path):
    out = tmp_path / 'robustness'
    assert study.main(['robustness', '--out', str(out), '--samples', '2', '--duration', '20',
                       '--factors', 'mass', 'rate', 'delay', '--monte-carlo', '16',
                       '--monte-carlo-scalar', '2']) == 0
    summary = json.loads((out / 'robustness.json').read_text())
    sweeps = summary['sweeps']
    assert set(sweeps) == {'mass', 'rate', 'delay'}
    assert sweeps['delay']['values'] == [0.0, 1.0]
    report = (out / 'report.md').read_text()
    for name in sweeps:
        assert (out / f'robustness_{name}.png').read_bytes()[:4] == b'\x89PNG'
        assert f'## {name}' in report
    mass = sweeps['mass']['results']
    # A 50 % heavier robot: the identified model tracks at least as well as the nominal one.
    assert mass['c_identified']['rms_position_error_m'][-1] <= mass['c'][
        'rms_position_error_m'][-1]
    rate = sweeps['rate']['results']['c']['rms_position_error_m']
    assert rate[0] > rate[-1]  # 10 Hz control tracks worse than 200 Hz
    monte_carlo = summary['monte_carlo']['rms_position_error_m']
    assert [len(monte_carlo[c]) for c in ('b', 'c', 'c_identified', 'd')] == [16, 16, 2, 2]
    assert (out / 'robustness_monte_carlo.png').is_file() and '## Monte Carlo' in report
    assert sorted(monte_carlo['c'])[8] < sorted(monte_carlo['b'])[8]  # medians
