"""Scenario types (declared builders) and route suites (data)."""
