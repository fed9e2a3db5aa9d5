"""The study's metrics on signals whose answers are known."""

import numpy as np
import pytest

from wmr_control.core.metrics import convergence_time_s, tracking_metrics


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


def test_settle_time_past_the_end_is_refused():
    with pytest.raises(ValueError, match='settle time 50 s is past the end'):
        tracking_metrics(np.arange(5.0), np.zeros(5), np.zeros(5), None, None, 50.0)
