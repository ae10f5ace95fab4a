"""eta-bench: the Bench2Drive closed-loop protocol on highway-env."""
from eta_bench.scenarios.registration import register_all as _register_all

_register_all()  # the Gymnasium ids, as `import highway_env` registers its own

__version__ = "0.1.0"
