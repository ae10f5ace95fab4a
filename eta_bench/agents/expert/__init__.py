"""The PDM-Lite-like privileged expert, one module per layer: route (path), forecast, junction
(yielding), lateral (lane changes, overtakes), speed (longitudinal), control; agent ties them;
dart perturbs its controls for demonstrations of recoveries."""
from eta_bench.agents.expert.agent import ExpertAgent
from eta_bench.agents.expert.config import ExpertConfig
from eta_bench.agents.expert.dart import DartConfig, DartExpert

__all__ = ["DartConfig", "DartExpert", "ExpertAgent", "ExpertConfig"]
