"""An external pose fused with the odometry (issue 21): the frame, the lag, no jumps."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.pose_fusion import (compose, FusionParams, interpolate_pose,
                                          PoseCorrection, poses_at, transform_between)
from wmr_control.core.trajectories import FigureEight
from wmr_control.errors import InvalidParameterError
from wmr_sim.closed_loop import ExternalPose, LoopConfig, simulate
from wmr_sim.plant import TrueGeometry


def test_the_transform_between_two_poses_maps_one_onto_the_other(rng):
    for _ in range(50):
        odometry = tuple(rng.uniform(-5.0, 5.0, 2)) + (rng.uniform(-math.pi, math.pi),)
        external = tuple(rng.uniform(-5.0, 5.0, 2)) + (rng.uniform(-math.pi, math.pi),)
        mapped = compose(transform_between(odometry, external), odometry)
        assert mapped[:2] == pytest.approx(external[:2], abs=1e-12)
        turn = math.remainder(mapped[2] - external[2], 2 * math.pi)
        assert turn == pytest.approx(0.0, abs=1e-12)


def test_the_corrected_pose_follows_the_external_one_with_its_time_constant():
    correction = PoseCorrection(FusionParams(time_constant_s=2.0, first_at_once=False))
    odometry, external = (3.0, 1.0, 0.4), (3.1, 0.9, 0.45)
    for k in range(21):                                # every 0.1 s for 2 s
        correction.update(0.1 * k, external, odometry)
    corrected = correction.apply(odometry)
    # The first update only starts the clock; 20 steps of 0.1 s then leave exp(-2 / 2).
    left = math.exp(-1.0)
    assert corrected[0] - external[0] == pytest.approx(-0.1 * left, rel=1e-9)
    assert corrected[1] - external[1] == pytest.approx(0.1 * left, rel=1e-9)
    assert corrected[2] - external[2] == pytest.approx(-0.05 * left, rel=1e-9)


def test_a_heading_correction_turns_the_robot_where_it_is_not_about_the_origin():
    # Far from the odometry's origin, a 0.1 rad correction applied to the transform would
    # swing the robot by a metre; applied at the robot it only turns it.
    correction = PoseCorrection(FusionParams(time_constant_s=1.0, first_at_once=False))
    odometry = (10.0, 0.0, 0.0)
    correction.update(0.0, odometry, odometry)
    correction.update(0.5, (10.0, 0.0, 0.1), odometry)
    corrected = correction.apply(odometry)
    assert corrected[:2] == pytest.approx((10.0, 0.0), abs=1e-12)
    assert corrected[2] == pytest.approx(0.1 * (1.0 - math.exp(-0.5)), rel=1e-9)


def test_the_first_external_pose_places_the_robot_and_zero_lag_is_a_raw_correction():
    placed = PoseCorrection()
    placed.update(0.0, (2.0, -1.0, 1.0), (0.0, 0.0, 0.0))
    assert placed.apply((0.0, 0.0, 0.0)) == pytest.approx((2.0, -1.0, 1.0))
    assert placed.apply((1.0, 0.0, 0.0)) == pytest.approx((2.0 + math.cos(1.0),
                                                           -1.0 + math.sin(1.0), 1.0))
    raw = PoseCorrection(FusionParams(time_constant_s=0.0))
    raw.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    raw.update(0.1, (0.3, 0.2, -0.1), (0.05, 0.0, 0.0))
    assert raw.apply((0.05, 0.0, 0.0)) == pytest.approx((0.3, 0.2, -0.1))
    with pytest.raises(InvalidParameterError, match='time_constant_s'):
        FusionParams(time_constant_s=-1.0)


def test_poses_interpolate_across_the_heading_wrap():
    between = interpolate_pose((0.0, 0.0, math.pi - 0.1), (1.0, 2.0, -math.pi + 0.1), 0.5)
    assert between[:2] == pytest.approx((0.5, 1.0))
    assert abs(between[2]) == pytest.approx(math.pi)


def _figure_eight(external):
    hidden = TrueGeometry(0.05 * 1.0025, 0.05 * 0.9975, 0.5 * 1.02)
    log = simulate(FigureEight(), LoopConfig(config='c', measurement='encoders', truth=hidden,
                                             duration_s=60.0, external_pose=external))
    error = np.hypot(log.column('e_x'), log.column('e_y'))[2000:]        # after 20 s
    steps = np.abs(np.diff(log.column('w_cmd')[100:]))
    return float(np.sqrt(np.mean(error ** 2))), float(steps.max())


def test_motion_capture_fused_with_the_odometry_tracks_the_true_frame_without_jumps():
    """The hidden robot of issue 21, uncalibrated, on encoder odometry; mocap at 10 Hz.

    Measured against odometry alone (true-pose RMS) and against a raw correction (the
    largest step of the commanded turn rate between two periods).
    """
    alone, alone_step = _figure_eight(None)
    fused, fused_step = _figure_eight(ExternalPose(every_steps=10, position_noise_m=0.001,
                                                   heading_noise_rad=0.005))
    raw, raw_step = _figure_eight(ExternalPose(every_steps=10, position_noise_m=0.001,
                                               heading_noise_rad=0.005,
                                               fusion=FusionParams(time_constant_s=0.0)))
    assert alone > 0.1                    # 0.17 m RMS: the odometry's drift
    assert fused < 0.003 and alone / fused > 50
    # The raw correction tracks the frame too, but jumps: each correction a step in the
    # command, several times the largest the fused loop makes (no larger than the odometry's).
    assert raw < 0.003
    assert raw_step > 3.0 * fused_step
    assert fused_step < 1.1 * alone_step


def test_poses_between_timed_samples_are_interpolated_and_never_made_up():
    """The tracker's true_pose source: interpolated at the odometry's stamps, or nothing."""
    times = [0.0, 0.1, 0.2, 0.6]
    poses = [(0.0, 0.0, 3.1), (0.1, 0.0, -3.1), (0.2, 0.1, -3.0), (0.2, 0.5, -3.0)]
    at = poses_at(times, poses, [0.0, 0.05, 0.1, 0.15], max_gap_s=0.25)
    assert_allclose(at[0], poses[0])
    assert_allclose(at[1], (0.05, 0.0, math.pi), atol=1e-12)  # across +-pi the short way
    assert_allclose(at[2], poses[1])
    assert_allclose(at[3][:2], (0.15, 0.05))
    assert poses_at(times, poses, [0.2], 0.25) == [poses[2]]
    assert poses_at(times, poses, [0.3], 0.25) is None          # a gap of 0.4 s
    assert poses_at(times, poses, [0.3], 0.5) is not None
    assert poses_at(times, poses, [-0.01], 0.25) is None        # before the first
    assert poses_at(times, poses, [0.61], 1.0) is None          # after the last
    assert poses_at(times, poses, [0.6], 1.0) == [poses[3]]
