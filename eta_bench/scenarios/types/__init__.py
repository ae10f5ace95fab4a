"""Builders of the 44 Bench2Drive scenario types, grouped by road family."""
