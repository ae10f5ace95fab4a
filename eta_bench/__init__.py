"""eta-bench: the Bench2Drive closed-loop protocol on highway-env."""

__version__ = "0.1.0"

# The world's version: what the simulated world does (bodies, rules, timing, traffic). Scores
# of different world versions are not comparable; every record carries the version it was
# driven in, and records without one were driven in world 1 (ghost ego, 60 s timeouts).
# 2: solid bodies, Bench2Drive's end rules, timing and geometry per type, background traffic.
world_version = 2

from eta_bench.scenarios.registration import register_all as _register_all  # noqa: E402

_register_all()  # the Gymnasium ids, as `import highway_env` registers its own
