"""python -m eta_bench.agents.eta: the latency bench; ... compact CHECKPOINT.pt ...: rewrite
checkpoints in the compact format."""
import sys

from eta_bench.agents.eta.bench import _main

sys.exit(_main(sys.argv[1:]))
