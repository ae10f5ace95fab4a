"""The PDM-Lite-like privileged expert (being written)."""
