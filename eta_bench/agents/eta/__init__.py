"""The ETA agents (base, async and the ablations, plus a blind MLP): configs (config),
checkpoints (checkpoints), f_large off the critical path (engine), the waypoint controller
(controller), the agents' tick (agent) and latency figures (bench). The names of each are
here too: `from eta_bench.agents.eta import make_agent`."""
from __future__ import annotations

from eta_bench.agents.eta.config import (AGENTS_DIR, CHECKPOINTS_ENV, checkpoint_dir, VARIANTS,
                                         CheckpointError, ConfigError, LossConfig, MlpConfig,
                                         TrainConfig, ControllerConfig, RuntimeConfig, AgentConfig,
                                         config_from_dict, load_config, tiny, build_model)  # noqa: F401
from eta_bench.agents.eta.checkpoints import (PRETRAINED, CHECKPOINT_FORMAT,
                                              CHECKPOINT_FORMAT_SELF_CONTAINED, save_checkpoint,
                                              encoder_digest, checkpoint_state, compact_checkpoint,
                                              load_checkpoint, save_encoder, load_encoder_state)  # noqa: F401
from eta_bench.agents.eta.controller import (PID, WaypointController)  # noqa: F401
from eta_bench.agents.eta.engine import (CallRecorder, LargeEncoderEngine)  # noqa: F401
from eta_bench.agents.eta.agent import (WARMUP_TICKS, LearnedAgent, EtaAgent, MlpAgent, make_agent,
                                        DEFAULT_BATCH, default_batch)  # noqa: F401
from eta_bench.agents.eta.bench import (synthetic_observations, bench_agents, model_sizes)  # noqa: F401
from eta_bench.agents.eta.bench import _main  # noqa: F401
