"""The study's metrics on signals whose answers are known."""

import numpy as np
import pytest

from wmr_control.core.metrics import (convergence_time_s, tracking_metrics,
                                      worst_window_fraction)


def test_convergence_time_is_the_last_crossing_into_the_band():
    t = np.arange(10.0)
    error = np.array([1.0, 0.5, 0.05, 0.2, 0.09, 0.02, 0.01, 0.0, 0.0, 0.0])
    assert convergence_time_s(t, error) == 4.0
    assert convergence_time_s(t, np.full(10, 0.5)) is None
    assert convergence_time_s(t, np.zeros(10)) == 0.0


def test_metrics_of_known_signals():
    t = np.arange(0.0, 10.0, 0.5)
    error = np.where(t < 2.0, 0.3, 0.04)
    heading = np.full(t.size, 0.1)
    torques = np.column_stack([np.full(t.size, 2.0), np.full(t.size, -1.0)])
    saturated = t < 1.0
    metrics = tracking_metrics(t, error, heading, torques, saturated, settle_time_s=2.0)
    assert metrics['rms_position_error_m'] == pytest.approx(0.04)
    assert metrics['max_position_error_m'] == pytest.approx(0.04)
    assert metrics['convergence_time_s'] == 2.0
    assert metrics['rms_heading_error_rad'] == pytest.approx(0.1)
    assert metrics['iae_position_m_s'] == pytest.approx(0.3 * 2.0 + 0.04 * 8.0)
    assert metrics['control_effort_N2m2s'] == pytest.approx(5.0 * 10.0)
    assert metrics['peak_torque_Nm'] == 2.0
    assert metrics['saturation_fraction'] == pytest.approx(0.1)


@pytest.mark.parametrize('saturated_s, worst', [
    ([], 0.0), ([(3.0, 3.05)], 0.05), ([(3.0, 3.05), (3.5, 3.55)], 0.1),
    ([(3.0, 3.05), (4.5, 4.55)], 0.05), ([(0.0, 0.5)], 0.5), ([(9.5, 10.0)], 0.5)],
    ids=['never', 'one burst', 'two in a second', 'two seconds apart', 'at the start',
         'at the end'])
def test_the_worst_second_is_the_largest_share_in_any_second(saturated_s, worst):
    """Issue 35: never saturated more than 5 % of any second (100 Hz steps, 10 s)."""
    t = np.arange(1001) * 0.01
    flags = np.zeros(t.size, dtype=bool)
    for start, end in saturated_s:
        flags[(t >= start - 1e-9) & (t < end - 1e-9)] = True
    assert worst_window_fraction(t, flags, 1.0) == pytest.approx(worst, abs=0.01)
    metrics = tracking_metrics(t, np.zeros(t.size), np.zeros(t.size), None, flags, 1.0)
    assert metrics['worst_second_saturation_fraction'] == worst_window_fraction(t, flags, 1.0)
    # The whole run's share hides a burst the worst second shows.
    assert metrics['saturation_fraction'] <= metrics['worst_second_saturation_fraction']


def test_a_run_shorter_than_the_window_is_one_window():
    t = np.arange(10) * 0.01
    assert worst_window_fraction(t, t < 0.03, 1.0) == pytest.approx(0.3)


def test_the_worst_second_counts_from_convergence_on():
    """The start onto a far reference (the paper's initial error) is not a host's burst."""
    t = np.arange(1001) * 0.01
    error = np.where(t < 0.5, 0.2, 0.001)          # converged at 0.5 s
    flags = (t < 0.2) | ((t >= 5.0) & (t < 5.08))
    metrics = tracking_metrics(t, error, np.zeros(t.size), None, flags, 1.0)
    assert metrics['convergence_time_s'] == 0.5
    assert metrics['worst_second_saturation_fraction'] == pytest.approx(0.08)
    # Never converged: the whole run counts, its start too.
    metrics = tracking_metrics(t, np.full(t.size, 0.2), np.zeros(t.size), None, flags, 1.0)
    assert metrics['worst_second_saturation_fraction'] == pytest.approx(0.2)


def test_settle_time_past_the_end_is_refused():
    with pytest.raises(ValueError, match='settle time 50 s is past the end'):
        tracking_metrics(np.arange(5.0), np.zeros(5), np.zeros(5), None, None, 50.0)
