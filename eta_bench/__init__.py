"""eta-bench: the Bench2Drive closed-loop protocol on highway-env."""

__version__ = "0.1.0"
