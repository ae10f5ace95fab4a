"""Known-answer tests of the comfort score in Bench2Drive's mode and in the physical mode."""
import math

import numpy as np
import pytest

from eta_bench.metrics.comfort import _phase_unwrap, comfort, metric_info_arrays, trace_to_metric_info
from eta_bench.record import DT

BOTH = ("b2d", "physical")


def trace(n, ax=0.0, ay=0.0, yaw=0.0, yaw_rate=0.0, speed=10.0):
    """A per-tick trace with only what comfort reads (plus x, y for metric_info)."""
    b = lambda v: np.broadcast_to(np.asarray(v, float), (n,)).copy()  # noqa: E731
    t = np.arange(n) * DT
    return {"x": speed * t, "y": np.zeros(n), "ax": b(ax), "ay": b(ay), "yaw": b(yaw),
            "yaw_rate": b(yaw_rate)}


@pytest.mark.parametrize("mode", BOTH)
def test_constant_speed_straight_line_is_fully_comfortable(mode):
    assert comfort(trace(100), mode=mode) == 1.0


@pytest.mark.parametrize("mode", BOTH)
def test_hard_braking_chunk_is_uncomfortable(mode):
    # 3 chunks of 20 ticks; the middle one brakes at -6 m/s2 < -4.05: 2 of 3 comfortable.
    # Chunks are filtered separately, so the step does not leak into its neighbours.
    ax = np.zeros(60)
    ax[20:40] = -6.0
    assert comfort(trace(60, ax=ax), mode=mode) == pytest.approx(2 / 3)


def circle(n, rate=0.5, speed=5.0):
    """Steady right turn at `rate` [rad/s]: centripetal acceleration speed * rate along the
    right vector (-sin yaw, cos yaw); |a| = 2.5 m/s2 < 4.89, constant, so no jerk."""
    yaw = rate * np.arange(n) * DT
    a = speed * rate
    return trace(n, ax=-a * np.sin(yaw), ay=a * np.cos(yaw), yaw=yaw, yaw_rate=rate)


def test_yaw_rate_quirk_half_a_radian_per_second():
    # 0.5 rad/s is inside the 0.95 bound, but Bench2Drive compares CARLA's deg/s with it:
    # 0.5 rad/s = 28.6 deg/s > 0.95, so every chunk fails in b2d mode.
    tr = circle(60)
    assert math.degrees(0.5) == pytest.approx(28.65, abs=0.01)
    assert comfort(tr, mode="physical") == 1.0
    assert comfort(tr, mode="b2d") == 0.0


def test_b2d_rejects_even_a_gentle_curve():
    # 0.02 rad/s (a 500 m radius at 10 m/s) = 1.15 deg/s > 0.95.
    tr = circle(40, rate=0.02, speed=10.0)
    assert comfort(tr, mode="physical") == 1.0
    assert comfort(tr, mode="b2d") == 0.0


def test_derivative_step_quirk_halves_jerk():
    # One 20-sample chunk with longitudinal acceleration ramping at 5 m/s3 from -3.5 to
    # 1.25 m/s2 (inside the acceleration bounds). Physical: jerk 5 > 4.13, uncomfortable.
    # b2d differentiates with dt = 0.1 s on 0.05 s samples: jerk 2.5, comfortable.
    ax = -3.5 + 5.0 * np.arange(20) * DT
    tr = trace(20, ax=ax)
    assert comfort(tr, mode="physical") == 0.0
    assert comfort(tr, mode="b2d") == 1.0


def test_yaw_acceleration_is_differentiated_only_in_physical_mode():
    # 10 samples, yaw rate ramping -0.4 .. 0.5 rad/s over 0.45 s: 2 rad/s2 > 1.93 while the
    # rate itself stays inside 0.95. Lateral/longitudinal acceleration are 0 (a spinning
    # standstill is enough for the test).
    rate = np.linspace(-0.4, 0.5, 10)
    assert comfort(trace(10, yaw_rate=rate), mode="physical") == 0.0
    # In b2d mode the "yaw acceleration" is the smoothed rate, and in deg/s it breaks the
    # yaw-rate bound anyway: uncomfortable there too, for another reason.
    assert comfort(trace(10, yaw_rate=rate), mode="b2d") == 0.0
    # A tiny slow ramp: 0.0 .. 0.009 rad/s (<= 0.52 deg/s) passes both modes.
    slow = np.linspace(0.0, 0.009, 10)
    assert [comfort(trace(10, yaw_rate=slow), mode=m) for m in BOTH] == [1.0, 1.0]


def test_partial_tail_is_dropped_and_short_episode_is_one_chunk():
    # 30 samples: one full chunk (comfortable) + 10-sample tail (braking, dropped) -> 1.0.
    ax = np.r_[np.zeros(20), np.full(10, -6.0)]
    assert comfort(trace(30, ax=ax)) == 1.0
    # 15 samples (<= 20): the whole episode is the one chunk -> 0.0.
    assert comfort(trace(15, ax=np.r_[np.zeros(10), np.full(5, -6.0)])) == 0.0


def test_too_short_to_filter_is_nan():
    assert math.isnan(comfort(trace(2)))
    assert math.isnan(comfort(trace(0)))


@pytest.mark.parametrize("mode", BOTH)
def test_metric_info_form_gives_the_same_answer(mode):
    ax = np.zeros(80)
    ax[40:60] = -6.0
    tr = {**circle(80, rate=0.3), "ax": ax}
    info = trace_to_metric_info(tr)
    assert set(info["0"]) == {"acceleration", "angular_velocity", "forward_vector",
                              "right_vector", "location", "rotation"}
    assert info["3"]["angular_velocity"][2] == pytest.approx(math.degrees(0.3))  # CARLA deg/s
    assert comfort(info, mode=mode) == comfort(tr, mode=mode)
    # Bench2Drive's script's own form: field -> list of per-tick vectors.
    arrays = {k: v.tolist() for k, v in metric_info_arrays(info).items()}
    assert comfort(arrays, mode=mode) == comfort(tr, mode=mode)


def test_carla_dict_style_vectors_are_accepted():
    ticks = [{"acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
              "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.5},  # deg/s
              "forward_vector": {"x": 1.0, "y": 0.0, "z": 0.0},
              "right_vector": {"x": 0.0, "y": 1.0, "z": 0.0},
              "location": {"x": float(i), "y": 0.0, "z": 0.0},
              "rotation": {"pitch": 0.0, "yaw": 0.0, "roll": 0.0}} for i in range(20)]
    assert comfort(ticks, mode="b2d") == 1.0  # 0.5 deg/s < 0.95
    assert comfort({str(i): t for i, t in enumerate(ticks)}, mode="physical") == 1.0


def test_unknown_mode_is_an_error():
    with pytest.raises(ValueError, match=r"comfort mode must be one of \('b2d', 'physical'\), not 'nuplan'"):
        comfort(trace(30), mode="nuplan")


def test_metric_info_tick_is_written_as_carlas_agents_write_it():
    # yaw 30 deg, yaw rate 0.1 rad/s: forward (cos, sin), right (-sin, cos), degrees, z = 0.
    tr = {"x": [1.5, 2.0], "y": [-3.0, -3.25], "ax": [0.5, 0.0], "ay": [-0.25, 0.0],
          "yaw": [math.radians(30.0), 0.0], "yaw_rate": [0.1, 0.0]}
    info = trace_to_metric_info(tr)
    assert list(info) == ["0", "1"]
    t0 = info["0"]
    assert t0["acceleration"] == [0.5, -0.25, 0.0]
    assert t0["angular_velocity"] == [0.0, 0.0, pytest.approx(math.degrees(0.1))]
    assert t0["forward_vector"] == [pytest.approx(math.sqrt(3) / 2), pytest.approx(0.5), 0.0]
    assert t0["right_vector"] == [pytest.approx(-0.5), pytest.approx(math.sqrt(3) / 2), 0.0]
    assert t0["location"] == [1.5, -3.0, 0.0]
    assert t0["rotation"] == [0.0, 0.0, pytest.approx(30.0)]
    # Heading along x: the right vector's x is written 0.0, never -0.0.
    assert info["1"]["right_vector"] == [0.0, 1.0, 0.0]
    assert math.copysign(1.0, info["1"]["right_vector"][0]) == 1.0


def test_bench2drives_unwrap_removes_whole_turns_between_samples():
    # A step of 4 is nearer one turn (2 pi = 6.283) than none: taken as a wrap and removed from
    # there on; the step of -3.5 back is the opposite wrap, the step of 3 none.
    got = _phase_unwrap(np.array([0.0, 4.0, 0.5, 3.5]))
    assert got == pytest.approx([0.0, 4.0 - 2 * math.pi, 0.5, 3.5])
    assert _phase_unwrap(np.array([1.0, 3.0, 0.2])) == pytest.approx([1.0, 3.0, 0.2])


def test_jerk_of_the_acceleration_magnitude_catches_a_lateral_ramp():
    # Heading along y, so x is lateral: |a| ramps 0.5 -> 4.5 m/s2 sideways in 10 samples
    # (8.89 m/s3 > 8.37), while the longitudinal acceleration and jerk stay 0 and the lateral
    # acceleration inside 4.89. Physical: uncomfortable by the magnitude's jerk alone; b2d's
    # 0.1 s step halves it to 4.44: comfortable.
    tr = trace(10, ax=np.linspace(0.5, 4.5, 10), yaw=math.pi / 2)
    assert comfort(tr, mode="physical") == 0.0
    assert comfort(tr, mode="b2d") == 1.0


def test_lateral_acceleration_is_along_the_right_vector_at_any_heading():
    # Heading 45 deg, a steady (-4, 4) m/s2: all of it sideways (5.66 > 4.89), none along the
    # heading. Uncomfortable in both modes.
    tr = trace(20, ax=-4.0, ay=4.0, yaw=math.pi / 4)
    assert [comfort(tr, mode=m) for m in BOTH] == [0.0, 0.0]
    # The same acceleration turned to 3.46 m/s2 sideways: comfortable.
    tr = trace(20, ax=-2.45, ay=2.45, yaw=math.pi / 4)
    assert [comfort(tr, mode=m) for m in BOTH] == [1.0, 1.0]


def test_every_chunk_uses_the_modes_filter_chain():
    # Two chunks, each the 5 m/s3 ramp of test_derivative_step_quirk_halves_jerk: b2d's 0.1 s
    # step keeps both comfortable, the physical step neither.
    ax = np.tile(-3.5 + 5.0 * np.arange(20) * DT, 2)
    assert comfort(trace(40, ax=ax), mode="b2d") == 1.0
    assert comfort(trace(40, ax=ax), mode="physical") == 0.0


def test_a_tail_one_sample_short_of_a_chunk_is_dropped():
    # 39 samples: one comfortable chunk and a 19-sample braking tail, dropped.
    ax = np.r_[np.zeros(20), np.full(19, -6.0)]
    assert comfort(trace(39, ax=ax)) == 1.0
    assert comfort(trace(40, ax=np.r_[ax, -6.0])) == 0.5
