"""Scoring constants of the Bench2Drive protocol, apart from the code that applies them."""
from __future__ import annotations

from eta_bench.record import EventKind, Termination

ABILITY_NAMES = ("Merging", "Overtaking", "Emergency_Brake", "Give_Way", "Traffic_Signs")

# Which Bench2Drive scenario types count for which ability (Bench2Drive's lists).
ABILITIES: dict[str, tuple[str, ...]] = {
    "Merging": (
        "CrossingBicycleFlow", "EnterActorFlow", "HighwayExit", "InterurbanActorFlow",
        "HighwayCutIn", "InterurbanAdvancedActorFlow", "MergerIntoSlowTraffic",
        "MergerIntoSlowTrafficV2", "NonSignalizedJunctionLeftTurn",
        "NonSignalizedJunctionRightTurn", "NonSignalizedJunctionLeftTurnEnterFlow",
        "ParkingExit", "SequentialLaneChange", "SignalizedJunctionLeftTurn",
        "SignalizedJunctionRightTurn", "SignalizedJunctionLeftTurnEnterFlow",
    ),
    "Overtaking": (
        "Accident", "AccidentTwoWays", "ConstructionObstacle", "ConstructionObstacleTwoWays",
        "HazardAtSideLane", "HazardAtSideLaneTwoWays", "ParkedObstacle",
        "ParkedObstacleTwoWays", "VehicleOpensDoorTwoWays",
    ),
    "Emergency_Brake": (
        "BlockedIntersection", "DynamicObjectCrossing", "HardBreakRoute",
        "OppositeVehicleTakingPriority", "OppositeVehicleRunningRedLight", "ParkingCutIn",
        "PedestrianCrossing", "ParkingCrossingPedestrian", "StaticCutIn", "VehicleTurningRoute",
        "VehicleTurningRoutePedestrian", "ControlLoss",
    ),
    "Give_Way": ("InvadingTurn", "YieldToEmergencyVehicle"),
    "Traffic_Signs": (
        "BlockedIntersection", "OppositeVehicleTakingPriority", "OppositeVehicleRunningRedLight",
        "PedestrianCrossing", "VehicleTurningRoute", "VehicleTurningRoutePedestrian",
        "EnterActorFlow", "CrossingBicycleFlow", "NonSignalizedJunctionLeftTurn",
        "NonSignalizedJunctionRightTurn", "NonSignalizedJunctionLeftTurnEnterFlow",
        "SignalizedJunctionLeftTurn", "SignalizedJunctionRightTurn",
        "SignalizedJunctionLeftTurnEnterFlow", "T_Junction", "VanillaNonSignalizedTurn",
        "VanillaSignalizedTurnEncounterGreenLight", "VanillaSignalizedTurnEncounterRedLight",
        "VanillaNonSignalizedTurnEncounterStopsign",
    ),
}

ALL_SCENARIO_TYPES: tuple[str, ...] = tuple(
    sorted({t for types in ABILITIES.values() for t in types})
)


def abilities_of(scenario_type: str) -> tuple[str, ...]:
    return tuple(a for a in ABILITY_NAMES if scenario_type in ABILITIES[a])


# The 27 types whose scenario runs a ScenarioTimeout (240 s, penalty 0.7) from its trigger to
# its end, during which the blocked test is off (b2d-scenarios.md section 0, R4, R11). The
# other 17 have none: ControlLoss, HardBreakRoute, DynamicObjectCrossing,
# ParkingCrossingPedestrian, PedestrianCrossing, ParkingCutIn, StaticCutIn, both
# OppositeVehicle*, both VehicleTurningRoute*, YieldToEmergencyVehicle, HighwayCutIn, 4 Vanilla*.
SCENARIO_TIMEOUT_TYPES: frozenset[str] = frozenset({
    "Accident", "AccidentTwoWays", "ParkedObstacle", "ParkedObstacleTwoWays",
    "ConstructionObstacle", "ConstructionObstacleTwoWays", "HazardAtSideLane",
    "HazardAtSideLaneTwoWays", "VehicleOpensDoorTwoWays", "BlockedIntersection",
    "InvadingTurn", "SignalizedJunctionLeftTurn", "NonSignalizedJunctionLeftTurn",
    "SignalizedJunctionLeftTurnEnterFlow", "NonSignalizedJunctionLeftTurnEnterFlow",
    "SignalizedJunctionRightTurn", "NonSignalizedJunctionRightTurn", "EnterActorFlow",
    "CrossingBicycleFlow", "HighwayExit", "MergerIntoSlowTraffic", "MergerIntoSlowTrafficV2",
    "InterurbanActorFlow", "InterurbanAdvancedActorFlow", "ParkingExit",
    "SequentialLaneChange", "T_Junction",
})
SCENARIO_TIMEOUT_S = 240.0  # [s]


def has_scenario_timeout(scenario_type: str) -> bool:
    return scenario_type in SCENARIO_TIMEOUT_TYPES


# Infraction factor per event kind (1.0: logged, no penalty). outside_route_lanes is
# applied as (1 - pct/100) once, see metrics.route.
PENALTY: dict[EventKind, float] = {
    EventKind.COLLISION_PEDESTRIAN: 0.50,
    EventKind.COLLISION_VEHICLE: 0.60,
    EventKind.COLLISION_LAYOUT: 0.65,
    EventKind.RED_LIGHT: 0.70,
    EventKind.STOP_SIGN: 0.80,
    EventKind.SCENARIO_TIMEOUT: 0.70,
    EventKind.YIELD_EMERGENCY: 0.70,
    EventKind.MIN_SPEED: 1.0,
}

# --- Result-file vocabulary (CARLA leaderboard 2.0 as used by Bench2Drive) ----------------

# Every record's `infractions` holds all of these keys, in the leaderboard's own order
# (its PENALTY_NAME_DICT values, then route_timeout), each a list of human-readable strings.
INFRACTION_KEYS: tuple[str, ...] = (
    "collisions_layout",
    "collisions_pedestrian",
    "collisions_vehicle",
    "red_light",
    "stop_infraction",
    "outside_route_lanes",
    "min_speed_infractions",
    "yield_emergency_vehicle_infractions",
    "scenario_timeouts",
    "route_dev",
    "vehicle_blocked",
    "route_timeout",
)

# Keys that are ignored when deciding success (logged, no penalty in Bench2Drive).
SUCCESS_IGNORED_KEYS: tuple[str, ...] = ("min_speed_infractions",)

# Messages the leaderboard's criteria write, for events whose log carries no detail text.
# Placeholders: x, y, z [m] (rounded to 3 decimals as CARLA), other (actor type), id.
_COLLISION_MESSAGE = (
    "Agent collided against object with type={other} and id={id} at (x={x}, y={y}, z={z})"
)
INFRACTION_MESSAGES: dict[str, str] = {
    "collisions_layout": _COLLISION_MESSAGE,
    "collisions_pedestrian": _COLLISION_MESSAGE,
    "collisions_vehicle": _COLLISION_MESSAGE,
    "red_light": "Agent ran a red light {id} at (x={x}, y={y}, z={z})",
    "stop_infraction": "Agent ran a stop with id={id} at (x={x}, y={y}, z={z})",
    "yield_emergency_vehicle_infractions": "Agent failed to yield to an emergency vehicle",
    "scenario_timeouts": "Agent timed out a scenario",
    "route_dev": "Agent deviated from the route at (x={x}, y={y}, z={z})",
    "vehicle_blocked": "Agent got blocked at (x={x}, y={y}, z={z})",
    "route_timeout": "Route timeout.",
}
# outside_route_lanes: word 8 of this message is the distance; the leaderboard parses it back.
OUTSIDE_LANES_MESSAGE = (
    "Agent went outside its route lanes for about {meters} meters ({pct}% of the completed route)"
)
# Bench2Drive's efficiency string; its tool reads the number back with EFFICIENCY_REGEX.
MIN_SPEED_MESSAGE = "Average speed is {pct}% of the surrounding traffic's one"
EFFICIENCY_REGEX = r"\b\d+\.?\d*%"

# --- Route status -----------------------------------------------------------------------

STATUS_PERFECT = "Perfect"  # reached, no infraction string at all (min-speed strings count)
STATUS_COMPLETED = "Completed"  # reached, something logged
SUCCESS_STATUSES: tuple[str, ...] = (STATUS_COMPLETED, STATUS_PERFECT)
STATUS_SIMULATION_CRASHED = "Failed - Simulation crashed"

# Status of a route that did not reach its end, by why it ended.
FAILURE_STATUS: dict[Termination, str] = {
    Termination.ROUTE_DEVIATION: "Failed - Agent deviated from the route",
    Termination.BLOCKED: "Failed - Agent got blocked",
    Termination.ROUTE_TIMEOUT: "Failed - Agent timed out",
    Termination.TICK_RUNTIME: "Failed - TickRuntime",
    Termination.AGENT_CRASHED: "Failed - Agent crashed",
    Termination.SIMULATION_CRASHED: STATUS_SIMULATION_CRASHED,
    Termination.AGENT_SETUP_FAILED: "Failed - Agent couldn't be set up",
}

# Leaderboard entry status and whether it is eligible (the leaderboard's ELIGIBLE_VALUES).
ELIGIBLE: dict[str, bool] = {
    "Started": False, "Finished": True, "Rejected": False, "Crashed": False, "Invalid": False,
}

# The leaderboard's `labels`, paired by position with the global-record keys in `values`.
RESULT_LABELS: tuple[tuple[str, str], ...] = (
    ("Avg. driving score", "score_composed"),
    ("Avg. route completion", "score_route"),
    ("Avg. infraction penalty", "score_penalty"),
    ("Collisions with pedestrians", "collisions_pedestrian"),
    ("Collisions with vehicles", "collisions_vehicle"),
    ("Collisions with layout", "collisions_layout"),
    ("Red lights infractions", "red_light"),
    ("Stop sign infractions", "stop_infraction"),
    ("Off-road infractions", "outside_route_lanes"),
    ("Route deviations", "route_dev"),
    ("Route timeouts", "route_timeout"),
    ("Agent blocked", "vehicle_blocked"),
    ("Yield emergency vehicles infractions", "yield_emergency_vehicle_infractions"),
    ("Scenario timeouts", "scenario_timeouts"),
    ("Min speed infractions", "min_speed_infractions"),
)

ROUND_DIGITS = 3  # leaderboard rounding of lengths, durations, std devs
ROUND_DIGITS_SCORE = 6  # leaderboard rounding of scores
RC_ROUND_DIGITS = 2  # RouteCompletionTest rounds the completed percentage

# --- Efficiency (MinimumSpeedRouteTest with Bench2Drive's settings) -------------------------

EFFICIENCY_CHECKPOINTS = 20  # checkpoints per route
EFFICIENCY_LAST_FRACTION = 0.95  # a last checkpoint is added when progress / length > this
EFFICIENCY_MAX = 1000.0  # [%] Bench2Drive's tool drops checkpoint values above this

# --- Comfort (Bench2Drive's "smoothness", bounds from nuPlan) -------------------------------

# Open interval (low, high) per smoothed signal; a chunk is comfortable when every sample of
# every signal lies strictly inside.
COMFORT_BOUNDS: dict[str, tuple[float, float]] = {
    "lon_acc": (-4.05, 2.40),  # [m/s2] longitudinal acceleration
    "lat_acc": (-4.89, 4.89),  # [m/s2] lateral acceleration
    "jerk_magnitude": (-8.37, 8.37),  # [m/s3] derivative of |a|
    "lon_jerk": (-4.13, 4.13),  # [m/s3] derivative of longitudinal acceleration
    "yaw_acc": (-1.93, 1.93),  # [rad/s2]
    "yaw_rate": (-0.95, 0.95),  # [rad/s]
}
COMFORT_CHUNK = 20  # [samples] non-overlapping chunk length; partial tail dropped
SAVGOL_WINDOW = 7  # [samples] Savitzky-Golay window (capped at the signal length)
SAVGOL_ORDER = 2  # polynomial order
B2D_DERIV_DT = 0.1  # [s] sample interval Bench2Drive's script assumes (its data is 20 Hz)
COMFORT_MODES: tuple[str, ...] = ("b2d", "physical")

# --- Ability scores ------------------------------------------------------------------------

TS_JUNCTION_MARGIN = 8.0  # [m] Traffic_Signs credit: RC must pass first junction + this
B2D_N_ROUTES = 220  # routes in the full Bench2Drive set (default for Bench2Drive's own files)

# Bench2Drive's ability_benchmark.py lists: ABILITIES with four names misspelled, as that
# script spells them (so those types count for no ability in its output), its abilities in its
# order; Traffic_Signs routes enter that ability twice. Used only to reproduce its numbers.
B2D_SCRIPT_SPELLING: dict[str, str] = {
    "VehicleOpensDoorTwoWays": "VehicleOpenDoorTwoWays",
    "MergerIntoSlowTraffic": "MergeIntoSlowTraffic",
    "ParkingCrossingPedestrian": "ParkingCrossingPedestrain",
    "VanillaNonSignalizedTurnEncounterStopsign": "VanillaNonSignalizedTurnEncouterStopsign",
}
B2D_SCRIPT_ABILITIES: dict[str, tuple[str, ...]] = {
    a: tuple(B2D_SCRIPT_SPELLING.get(t, t) for t in ABILITIES[a])
    for a in ("Overtaking", "Merging", "Emergency_Brake", "Give_Way", "Traffic_Signs")
}
