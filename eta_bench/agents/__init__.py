"""Agents: one small interface, an explicit registry; the expert is just another agent."""
