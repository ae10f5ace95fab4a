"""f_large off the critical path: the engine that runs the large encoder on the frame of half
a second ago (in this process, another process or on a GPU) and the call recorder of the
latency figures."""
from __future__ import annotations

import collections
import math
import os
import threading
import time
from typing import Callable

import torch
from torch import nn

from eta_bench.agents.large_worker import pick_cached, select_batch


class CallRecorder(nn.Module):
    """Wraps an encoder; every call records (thread id, batch size, seconds). Tests use it to show
    that the critical path never calls f_large, and that the worker batches frames."""

    def __init__(self, module: nn.Module, keep: int = 100_000):
        super().__init__()
        self.module = module
        self.calls: collections.deque = collections.deque(maxlen=keep)
        self._lock = threading.Lock()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t0 = time.perf_counter()
        y = self.module(x)
        with self._lock:
            self.calls.append((threading.get_ident(), int(x.shape[0]), time.perf_counter() - t0))
        return y

    def frames_per_s(self) -> float | None:
        with self._lock:
            calls = list(self.calls)
        busy = sum(c[2] for c in calls)
        return sum(c[1] for c in calls) / busy if busy > 0 else None


class LargeEncoderEngine:
    """A worker thread that encodes queued frames with f_large, several at once when several wait,
    into a feature cache keyed by frame time [ms] (runtime.large_worker = "thread"; the default is
    the child process of eta_bench.agents.large_worker). torch releases the GIL inside its ops, so
    the worker computes on another core, but its Python between ops contends with the critical path.

    Frames that can no longer be the freshest usable one for any tick are dropped unencoded, so the
    worker never falls behind by more than a batch. `stream`: one per route slot of a batched run
    (its own frame times, route and cache); waiting frames of all streams are encoded together.
    """

    def __init__(self, encode: Callable[[torch.Tensor], torch.Tensor], max_batch: int = 8, threads: int = 1,
                 nice: int = 0):
        self.encode, self.max_batch, self.threads, self.nice = encode, max_batch, threads, nice
        self._cv = threading.Condition()
        self._queue: collections.deque = collections.deque()  # (stream, epoch, key, image (3, H, W))
        self._caches: dict[int, dict[int, torch.Tensor]] = collections.defaultdict(dict)  # by stream
        # frames older than the newest one at or before a stream's wanted key are useless
        self._wants: dict[int, float] = collections.defaultdict(lambda: -math.inf)
        self._epochs: dict[int, int] = collections.defaultdict(int)
        self._stop = False
        self.batch_sizes: list[int] = []
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="eta-large-encoder", daemon=True)
        self._thread.start()

    def reset(self, stream: int = 0) -> None:
        """A new route on `stream`: frame times restart; in-flight results of its old route are
        discarded."""
        with self._cv:
            self._epochs[stream] += 1
            kept = [item for item in self._queue if item[0] != stream]
            self._queue.clear()
            self._queue.extend(kept)
            self._caches[stream].clear()
            self._wants[stream] = -math.inf

    def submit(self, key: int, image: torch.Tensor, stream: int = 0) -> None:
        with self._cv:
            self._queue.append((stream, self._epochs[stream], key, image))
            self._cv.notify_all()

    def lookup(self, want: int, stream: int = 0) -> tuple[int, torch.Tensor] | None:
        """The features of frame `want`; else the newest frame before it; else the earliest one
        cached (the first ticks of a route); None if nothing is cached yet."""
        with self._cv:
            self._wants[stream] = max(self._wants[stream], want)
            return pick_cached(self._caches[stream], want)

    def wait_any(self, timeout: float = 60.0, stream: int = 0) -> None:
        """Block until some frame of this route is encoded (only the very first tick does this)."""
        with self._cv:
            cache = self._caches[stream]
            if not self._cv.wait_for(lambda: bool(cache) or self._stop, timeout):
                raise RuntimeError(f"f_large worker produced nothing in {timeout:.0f} s")

    def wait_key(self, key: int, timeout: float = 60.0, stream: int = 0) -> bool:
        """Block until the frame `key` (submitted earlier) is encoded; False if it already was."""
        with self._cv:
            self._wants[stream] = max(self._wants[stream], key)
            cache = self._caches[stream]
            if key in cache:
                return False
            if not self._cv.wait_for(lambda: key in cache or self._stop, timeout):
                raise RuntimeError(f"f_large worker did not encode frame {key} ms in {timeout:.0f} s")
            return True

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=10.0)

    def _take(self) -> list[tuple[int, int, torch.Tensor]]:
        batch, dropped = select_batch(self._queue, self._epochs, self._wants, self.max_batch)
        self.dropped += dropped
        return batch

    def _run(self) -> None:
        torch.set_num_threads(self.threads)
        if self.nice and hasattr(os, "setpriority"):
            try:  # this thread only: Linux applies PRIO_PROCESS to a thread id
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
            except OSError:
                pass
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._stop)
                if self._stop:
                    return
                batch = [(st, self._epochs[st], k, img) for st, k, img in self._take()]
            if not batch:
                continue
            with torch.inference_mode():
                feats = self.encode(torch.stack([img for *_, img in batch]))
            with self._cv:
                self.batch_sizes.append(len(batch))
                for (st, epoch, k, _), f in zip(batch, feats):
                    if epoch == self._epochs[st]:
                        self._caches[st][k] = f[None]
                self._cv.notify_all()


# --- the agents -----------------------------------------------------------------------------------
