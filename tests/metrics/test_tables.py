"""The protocol's tables against the spec's own lists."""
from __future__ import annotations

from eta_bench.metrics.tables import (ABILITIES, ALL_SCENARIO_TYPES, B2D_SCRIPT_ABILITIES,
                                      SCENARIO_TIMEOUT_TYPES, has_scenario_timeout)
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


def test_bench2drive_script_lists_are_the_abilities_with_its_four_misspellings():
    # Bench2Drive's ability_benchmark.py, as it spells them: these four match no type.
    misspelled = {"VehicleOpenDoorTwoWays", "MergeIntoSlowTraffic", "ParkingCrossingPedestrain",
                  "VanillaNonSignalizedTurnEncouterStopsign"}
    named = {t for types in B2D_SCRIPT_ABILITIES.values() for t in types}
    assert named - set(ALL_SCENARIO_TYPES) == misspelled
    assert list(B2D_SCRIPT_ABILITIES) == ["Overtaking", "Merging", "Emergency_Brake", "Give_Way",
                                          "Traffic_Signs"]
    for ability, types in ABILITIES.items():
        assert len(B2D_SCRIPT_ABILITIES[ability]) == len(types)
    # The four types their right names would count for no ability there.
    assert len({t for types in ABILITIES.values() for t in types} - named) == 4
