"""eta-bench: the Bench2Drive closed-loop protocol on highway-env."""

__version__ = "0.1.0"

from eta_bench.scenarios.registration import register_all as _register_all  # noqa: E402

_register_all()  # the Gymnasium ids, as `import highway_env` registers its own
