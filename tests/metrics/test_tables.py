"""The protocol's tables against the spec's own lists."""
from __future__ import annotations

from eta_bench.metrics.tables import (ALL_SCENARIO_TYPES, SCENARIO_TIMEOUT_TYPES,
                                      has_scenario_timeout)
from eta_bench.scenarios import registry


def test_scenario_timeout_types_are_the_27_of_the_spec():
    # b2d-scenarios.md, section 0: "No STO in: ControlLoss, HardBreakRoute, ..., 4 Vanilla*".
    without = {
        "ControlLoss", "HardBreakRoute", "DynamicObjectCrossing", "ParkingCrossingPedestrian",
        "PedestrianCrossing", "ParkingCutIn", "StaticCutIn", "OppositeVehicleTakingPriority",
        "OppositeVehicleRunningRedLight", "VehicleTurningRoute", "VehicleTurningRoutePedestrian",
        "YieldToEmergencyVehicle", "HighwayCutIn", "VanillaNonSignalizedTurn",
        "VanillaNonSignalizedTurnEncounterStopsign", "VanillaSignalizedTurnEncounterGreenLight",
        "VanillaSignalizedTurnEncounterRedLight",
    }
    assert len(without) == 17 and without <= set(ALL_SCENARIO_TYPES)
    assert SCENARIO_TIMEOUT_TYPES == set(ALL_SCENARIO_TYPES) - without
    assert len(SCENARIO_TIMEOUT_TYPES) == 27
    assert set(registry.all_types()) >= SCENARIO_TIMEOUT_TYPES
    assert has_scenario_timeout("Accident") and not has_scenario_timeout("ControlLoss")
