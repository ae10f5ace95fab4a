"""The PDM-Lite-like privileged expert, one module per layer: route (path), forecast, junction
(yielding), lateral (lane changes, overtakes), speed (longitudinal), control; agent ties them."""
from eta_bench.agents.expert.agent import ExpertAgent
from eta_bench.agents.expert.config import ExpertConfig

__all__ = ["ExpertAgent", "ExpertConfig"]
