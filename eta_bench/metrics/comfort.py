"""Bench2Drive's comfort (smoothness) score, in its script's quirky form and in a correct one."""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.signal import savgol_filter

from eta_bench.metrics import tables as T
from eta_bench.record import DT, EpisodeLog

# CARLA's metric_info.json fields, per tick; Bench2Drive's agents write each as a list
# [x, y, z] ([roll, pitch, yaw] for rotation) and its script indexes them that way.
METRIC_INFO_FIELDS = (
    "acceleration",  # [m/s2] world frame
    "angular_velocity",  # [deg/s] world frame, z is the yaw rate (CARLA logs degrees)
    "forward_vector",  # unit vector
    "right_vector",  # unit vector
    "location",  # [m]
    "rotation",  # [deg] roll, pitch, yaw
)
_DICT_ORDER = {"rotation": ("roll", "pitch", "yaw")}  # CARLA's dict style -> list order


# --- inputs -------------------------------------------------------------------------------


def trace_to_metric_info(trace: Mapping[str, Sequence[float]]) -> dict[str, dict]:
    """A per-tick metric_info dict, keyed by step "0", "1", ..., from an EpisodeLog trace.

    Written as Bench2Drive's agents write it (lists, CARLA units): angular velocity and rotation
    in degrees, z = 0. The trace's yaw is clockwise seen from above with y to the right of x,
    as CARLA's, so forward = (cos yaw, sin yaw) and right = (-sin yaw, cos yaw).
    """
    x, y = np.asarray(trace["x"], float), np.asarray(trace["y"], float)
    yaw = np.asarray(trace["yaw"], float)
    ax, ay = np.asarray(trace["ax"], float), np.asarray(trace["ay"], float)
    yaw_rate_deg = np.degrees(np.asarray(trace["yaw_rate"], float))
    c, s = np.cos(yaw), np.sin(yaw)
    out = {}
    for t in range(x.size):
        out[str(t)] = {
            "acceleration": [float(ax[t]), float(ay[t]), 0.0],
            "angular_velocity": [0.0, 0.0, float(yaw_rate_deg[t])],
            "forward_vector": [float(c[t]), float(s[t]), 0.0],
            "right_vector": [float(-s[t]) + 0.0, float(c[t]), 0.0],  # + 0.0: no "-0.0"
            "location": [float(x[t]), float(y[t]), 0.0],
            "rotation": [0.0, 0.0, float(math.degrees(yaw[t]))],
        }
    return out


def _vec(field: str, v) -> list[float]:
    """One metric_info value as a list, accepting CARLA's dict style too."""
    if isinstance(v, Mapping):
        keys = _DICT_ORDER.get(field, ("x", "y", "z"))
        return [float(v[k]) for k in keys]
    return [float(a) for a in v]


def metric_info_arrays(metric_info) -> dict[str, np.ndarray]:
    """metric_info (dict keyed by step, or a list of per-tick dicts) -> field -> (T, 3) arrays."""
    if isinstance(metric_info, Mapping):
        steps = sorted(metric_info, key=lambda k: int(k))
        ticks = [metric_info[k] for k in steps]
    else:
        ticks = list(metric_info)
    return {
        f: np.array([_vec(f, tick[f]) for tick in ticks], dtype=np.float64).reshape(-1, 3)
        for f in ("acceleration", "angular_velocity", "forward_vector", "right_vector")
    }


def _signals(source, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(acc (T,2), forward (T,2), right (T,2), yaw rate (T,)) from any accepted input.

    The yaw rate is returned as the chosen mode reads it: deg/s for "b2d" (what CARLA logs and
    Bench2Drive's script compares with the rad/s bound), rad/s for "physical".
    """
    if isinstance(source, EpisodeLog):
        source = source.trace
    if isinstance(source, Mapping) and "ax" in source:  # a trace
        yaw = np.asarray(source["yaw"], float)
        acc = np.stack([np.asarray(source["ax"], float), np.asarray(source["ay"], float)], -1)
        fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
        right = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
        rate = np.asarray(source["yaw_rate"], float)  # [rad/s]
        return acc, fwd, right, (np.degrees(rate) if mode == "b2d" else rate)
    if isinstance(source, Mapping) and "acceleration" in source:  # field -> per-tick vectors
        arr = {f: np.array([_vec(f, v) for v in source[f]], float).reshape(-1, 3)
               for f in ("acceleration", "angular_velocity", "forward_vector", "right_vector")}
    else:  # metric_info, keyed by step or a list of ticks
        arr = metric_info_arrays(source)
    rate = arr["angular_velocity"][:, 2]  # [deg/s]
    return (arr["acceleration"][:, :2], arr["forward_vector"][:, :2], arr["right_vector"][:, :2],
            rate if mode == "b2d" else np.radians(rate))


# --- the score ----------------------------------------------------------------------------


def _phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """Bench2Drive's (nuPlan's) heading unwrap: remove 2 pi jumps between successive samples."""
    adjustments = np.zeros_like(headings)
    adjustments[1:] = np.cumsum(np.round(np.diff(headings) / (2.0 * np.pi)))
    return headings - 2.0 * np.pi * adjustments


def _chunk_comfortable(acc: np.ndarray, fwd: np.ndarray, right: np.ndarray,
                       yaw_rate: np.ndarray, mode: str, dt: float) -> bool:
    """Whether every smoothed sample of one chunk lies strictly inside every bound.

    Same filter chain in both modes (smooth, then differentiate the smoothed signal, as the
    script does). "b2d" keeps the script's quirks: the yaw rate (deg/s) is unwrapped as if it
    were an angle in radians, "yaw acceleration" is the smoothed yaw rate itself, and
    derivatives use a 0.1 s step on 20 Hz samples (halving jerks). "physical" uses rad/s, no
    unwrap (a rate is not an angle), differentiates the yaw rate and uses the true step `dt`.
    """
    n = len(acc)
    window = min(T.SAVGOL_WINDOW, n)

    def smooth(v, deriv=0, delta=1.0):
        return savgol_filter(v, window_length=window, polyorder=T.SAVGOL_ORDER,
                             deriv=deriv, delta=delta, axis=-1)

    # Shape: (n,) each
    lon_acc = smooth(np.einsum("ij,ij->i", acc, fwd))
    lat_acc = smooth(np.einsum("ij,ij->i", acc, right))
    magnitude = smooth(np.hypot(acc[:, 0], acc[:, 1]))
    if mode == "b2d":
        rate = _phase_unwrap(yaw_rate)
        yaw_rate_s = smooth(rate)
        yaw_acc = smooth(rate)  # the script's "yaw acceleration": never differentiated
        step = T.B2D_DERIV_DT
    else:
        yaw_rate_s = smooth(yaw_rate)
        yaw_acc = smooth(yaw_rate_s, deriv=1, delta=dt)
        step = dt
    signals = {
        "lon_acc": lon_acc,
        "lat_acc": lat_acc,
        "jerk_magnitude": smooth(magnitude, deriv=1, delta=step),
        "lon_jerk": smooth(lon_acc, deriv=1, delta=step),
        "yaw_acc": yaw_acc,
        "yaw_rate": yaw_rate_s,
    }
    return all(bool(np.all((s > T.COMFORT_BOUNDS[k][0]) & (s < T.COMFORT_BOUNDS[k][1])))
               for k, s in signals.items())


def comfort(source, mode: str = "b2d", dt: float = DT) -> float:
    """Share of comfortable 20-sample chunks, 0..1 (tables report it x100).

    `source`: an EpisodeLog, its trace dict (ax, ay, yaw, yaw_rate), a metric_info dict keyed
    by step (or list of per-tick dicts, CARLA keys, lists or {x,y,z} dicts), or a dict of
    per-tick vector lists as Bench2Drive's script builds. `dt` [s]: true sample interval,
    used by "physical" mode only. Chunks are non-overlapping, the partial tail is dropped,
    and an episode of <= 20 samples is one chunk. Returns NaN below 3 samples, where the
    order-2 filter is undefined (Bench2Drive's script raises there).
    """
    if mode not in T.COMFORT_MODES:
        raise ValueError(f"comfort mode must be one of {T.COMFORT_MODES}, not {mode!r}")
    acc, fwd, right, rate = _signals(source, mode)
    n = len(acc)
    if n <= T.SAVGOL_ORDER:
        return float("nan")
    if n <= T.COMFORT_CHUNK:
        return 1.0 if _chunk_comfortable(acc, fwd, right, rate, mode, dt) else 0.0
    m = T.COMFORT_CHUNK
    ok = [_chunk_comfortable(acc[i:i + m], fwd[i:i + m], right[i:i + m], rate[i:i + m], mode, dt)
          for i in range(0, n - m + 1, m)]
    return sum(ok) / len(ok)
