"""The loop's timing guard: a host too late for the loop stops the robot, a burst does not."""

import numpy as np
import pytest

from wmr_control.core.lateness import LatenessGuard, LatenessLimits
from wmr_control.errors import InvalidParameterError

PERIOD_S = 0.01


def run(guard: LatenessGuard, lateness_s, start_s: float = 0.0):
    """Feed one command per 10-ms sample; give the stamp of the first fault, or None."""
    for k, lateness in enumerate(lateness_s):
        found = guard.update(start_s + k * PERIOD_S, lateness)
        if found is not None:
            return found.t_s
    return None


def test_a_host_late_throughout_stops_once_half_a_second_of_it_is_seen():
    guard = LatenessGuard()
    t_s = run(guard, [0.15] * 200)
    assert t_s == pytest.approx(0.5)
    assert guard.fault.late == guard.fault.commands == 50
    assert guard.fault.worst_s == pytest.approx(0.15)
    assert guard.update(3.0, 0.0) is None and guard.fault is not None   # latched


@pytest.mark.parametrize('late_commands, stops', [(25, False), (26, True)])
def test_more_than_half_of_a_window_late_stops_half_does_not(late_commands, stops):
    lateness = [0.0] * 100 + [0.2] * late_commands + [0.0] * 100
    assert (run(LatenessGuard(), lateness) is not None) == stops


def test_a_burst_of_lateness_in_a_host_that_keeps_up_is_no_fault():
    """A 0.2-s stall (a collection): the commands it held all late, then on time again."""
    rng = np.random.default_rng(7)
    lateness = list(rng.uniform(0.0, 0.02, 300))
    lateness[100:120] = np.linspace(0.2, 0.01, 20)
    assert run(LatenessGuard(), lateness) is None


def test_on_time_commands_at_the_bound_are_no_fault():
    assert run(LatenessGuard(LatenessLimits(stop_after_s=0.1)), [0.1] * 300) is None


def test_one_late_command_after_a_gap_is_not_a_window_of_them():
    guard = LatenessGuard()
    assert run(guard, [0.0] * 100) is None
    assert guard.update(3.0, 0.3) is None and guard.fault is None
    assert run(guard, [0.3] * 30, start_s=3.01) == pytest.approx(3.25)


def test_clear_judges_a_fresh_window_and_a_clock_that_went_back_starts_again():
    guard = LatenessGuard()
    assert run(guard, [0.3] * 60) == pytest.approx(0.5)
    guard.clear()
    assert guard.fault is None
    assert run(guard, [0.3] * 50, start_s=1.0) is None     # less than a window since the clear
    assert guard.update(1.5, 0.3) is not None
    guard.clear()
    assert run(guard, [0.3] * 45, start_s=5.0) is None
    assert run(guard, [0.3] * 45, start_s=2.0) is None     # back in time: a window from there


def test_the_fault_says_what_was_late_by_how_much_and_what_to_do():
    guard = LatenessGuard(LatenessLimits(stop_after_s=0.12, window_s=0.4))
    run(guard, [0.0, 0.0, 0.25] * 40)
    assert guard.fault is None                            # a third: no
    run(guard, [0.25] * 40, start_s=2.0)
    message = guard.fault.message
    assert '21 of 21 wheel commands in 0.4 s left more than 120 ms' in message
    assert 'worst 250 ms' in message and 'realtime_priority' in message


@pytest.mark.parametrize('field, value', [('stop_after_s', 0.0), ('window_s', -1.0),
                                          ('share', 1.0), ('share', float('nan'))])
def test_limits_that_cannot_judge_are_refused_by_name(field, value):
    with pytest.raises(InvalidParameterError, match=f'LatenessLimits.{field}'):
        LatenessLimits(**{field: value})
