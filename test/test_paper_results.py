"""The paper's reported results, and what tracking P instead of C changes."""

import pytest

from wmr_control.core.trajectories import FigureEight, Square
from wmr_sim.closed_loop import LoopConfig, simulate


@pytest.fixture(scope='module')
def runs():
    results = {}
    for name, trajectory in (('square', Square()), ('figure8', FigureEight())):
        for point in ('P', 'C'):
            for config in ('a', 'c'):
                log = simulate(trajectory, LoopConfig(config=config, tracked_point=point))
                results[name, point, config] = log.metrics()
    return results


@pytest.mark.parametrize('config', ['a', 'c'])
def test_square_with_c_converges_in_8_to_11_s_and_stays_under_0_1_m(runs, config):
    metrics = runs['square', 'C', config]
    assert 8.0 <= metrics['convergence_time_s'] <= 11.0
    assert metrics['max_position_error_m'] < 0.1


@pytest.mark.parametrize('config', ['a', 'c'])
def test_figure_eight_with_c_stays_under_0_1_m_after_convergence(runs, config):
    metrics = runs['figure8', 'C', config]
    assert metrics['convergence_time_s'] is not None
    assert metrics['convergence_time_s'] < 5.0
    assert metrics['max_position_error_m'] < 0.1
    # The paper's "errors are always nonzero" on the figure-eight: a few centimetres.
    assert metrics['rms_position_error_m'] > 0.01


@pytest.mark.parametrize('trajectory', ['square', 'figure8'])
@pytest.mark.parametrize('config', ['a', 'c'])
def test_tracking_p_cuts_the_steady_state_error_tenfold(runs, trajectory, config):
    with_c = runs[trajectory, 'C', config]['rms_position_error_m']
    with_p = runs[trajectory, 'P', config]['rms_position_error_m']
    assert with_p * 10 <= with_c
