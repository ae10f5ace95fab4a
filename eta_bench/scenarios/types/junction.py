"""Scenario types at junctions: lights, stop signs, priorities, crossing actors."""
