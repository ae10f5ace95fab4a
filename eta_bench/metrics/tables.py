"""Scoring constants of the Bench2Drive protocol, apart from the code that applies them."""
from __future__ import annotations

from eta_bench.record import EventKind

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
