"""The expert's tunables (expert/expert.toml) and the constants of the world it plans in."""
from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass

CONFIG_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "..", "expert", "expert.toml")
EGO_L, EGO_W = 5.0, 2.0  # [m] highway-env's car
HW = dict(a=3.0, b=5.0, s0=10.0, T=1.5)  # highway-env traffic IDM (centre-to-centre s0)
STATIC_KINDS = {"cone", "parked", "accident", "debris", "door"}
VEHICLE_KINDS = {"vehicle", "emergency"}
WALKER_KINDS = {"pedestrian", "bicycle"}


@dataclass(frozen=True)
class ExpertConfig:
    """All tunables of the expert (units in expert/expert.toml); sections flattened as
    <section>_<name>. Loading names the file and the key that is wrong."""

    speed_limit_share: float = 1.0
    speed_lat_acc: float = 2.5
    speed_yaw_rate: float = 0.6
    speed_junction_speed: float = 8.0
    speed_decel_plan: float = 1.5
    speed_min_radius: float = 6.0
    idm_acc: float = 2.0
    idm_decel: float = 2.5
    idm_delta: float = 4.0
    idm_s0_vehicle: float = 4.0
    idm_t_vehicle: float = 1.0
    idm_s0_light: float = 1.0
    idm_s0_stop: float = 1.5
    idm_s0_gate: float = 0.5
    idm_t_line: float = 0.1
    idm_leader_range: float = 80.0
    idm_lateral_margin: float = 0.4
    idm_obstacle_s0: float = 9.0
    control_acc_max: float = 2.0
    control_decel_max: float = 5.0
    control_jerk: float = 3.5
    control_jerk_emergency: float = 12.0
    control_steer_rate: float = 1.5
    control_lookahead_extra: float = 1.0
    forecast_horizon: float = 2.5
    forecast_horizon_lc: float = 1.1
    forecast_dt: float = 0.25
    forecast_ego_length_scale: float = 1.3
    forecast_ego_width_scale: float = 1.2
    forecast_actor_length_scale: float = 1.2
    forecast_ped_min_size: float = 3.0
    forecast_ped_min_speed: float = 0.5
    forecast_plan_min_speed: float = 2.0
    forecast_actor_range: float = 60.0
    forecast_brake_min: float = 1.0
    junction_check_dist: float = 35.0
    junction_horizon: float = 8.0
    junction_pet_before: float = 1.0
    junction_pet_after: float = 2.5
    junction_walker_pet_before: float = 0.5
    junction_walker_pet_after: float = 0.5
    junction_go_acc: float = 1.5
    junction_radius: float = 1.4
    junction_close_margin: float = 0.5
    junction_actor_range: float = 90.0
    junction_conflict_margin: float = 0.6
    junction_wait_back: float = 0.5
    junction_creep: float = 2.5
    junction_yield_decel: float = 3.5
    junction_yield_reaction: float = 0.5
    junction_yield_margin: float = 1.0
    junction_yield_corridor: float = 0.3
    junction_nose_clear: float = 0.5
    lane_change_follower_brake: float = 2.0
    lane_change_follower_time_gap: float = 0.8
    lane_change_leader_gap: float = 4.0
    lane_change_ramp_min: float = 8.0
    lane_change_ramp_time: float = 1.2
    lane_change_check_dist: float = 40.0
    lane_change_nudge: float = 1.0
    lane_change_lean: float = 1.3
    overtake_detect_range: float = 45.0
    overtake_slow_share: float = 0.5
    overtake_margin_before: float = 3.0
    overtake_margin_after: float = 6.0
    overtake_zone_extra: float = 10.0
    overtake_time_margin: float = 0.2
    overtake_time_margin_per_mps: float = 0.1
    overtake_nudge_max: float = 1.3
    overtake_nudge_margin: float = 0.5
    overtake_nudge_moving_share: float = 0.5
    overtake_oncoming_reaction: float = 1.0
    overtake_oncoming_decel: float = 2.5
    overtake_oncoming_gap: float = 12.0
    emergency_detect_range: float = 100.0
    walker_range: float = 40.0
    walker_kerb_lateral: float = 5.0
    walker_facing: float = 1.0
    walker_margin: float = 1.0
    walker_decel: float = 4.0
    walker_reaction: float = 0.3
    walker_min_speed: float = 1.5
    cut_in_speed: float = 0.5
    cut_in_angle: float = 0.35
    cut_in_gap_min: float = 0.2
    cut_in_gap_max: float = 2.5
    cut_in_decel: float = 4.5
    cut_in_min_speed: float = 4.0

    @staticmethod
    def load(path: str = CONFIG_PATH) -> "ExpertConfig":
        with open(path, "rb") as f:
            raw = tomllib.load(f)
        flat = {f"{sec}_{k}": float(v) for sec, d in raw.items() for k, v in d.items()}
        known = {f.name for f in dataclasses.fields(ExpertConfig)}
        unknown = sorted(set(flat) - known)
        if unknown:
            raise ValueError(f"{path}: unknown expert tunables {unknown}")
        return ExpertConfig(**flat)
