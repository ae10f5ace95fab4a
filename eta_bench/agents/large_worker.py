"""f_large in its own process: the async agents' large encoder off the critical path, with no
share of the agent's interpreter (no GIL contention with f_small, the forecaster and the action
model, which a worker thread has).

Parent side: `LargeEncoderProcess`, with the interface of the worker-thread engine (`submit`,
`lookup`, `wait_key`, `wait_any`, `reset`, `close`, `batch_sizes`, `dropped`). Each takes a
`stream`: one per route slot of a batched run, each with its own frame times, route (epoch) and
cache; the child encodes the waiting frames of all streams in one batch. Child side: `main()`,
run as `python -m eta_bench.agents.large_worker`; it talks over its stdin/stdout pipes with
length-prefixed messages (multiprocessing.connection framing), so it works from the runner's
daemonic worker processes too, which may not start multiprocessing children. The child exits when
its stdin closes, so it never outlives its agent's process.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import mmap
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import time
from multiprocessing.connection import Connection

import numpy as np
import torch

_HEADER = struct.Struct("<qqqqq")  # stream, epoch, frame key [ms], wanted key [ms] (the consumer's latest), seq
_SEQ = struct.Struct("<q")  # each frame slot starts with the sequence number of the frame in it
SLOTS = 64  # frames in the shared ring; a frame older than SLOTS submits is dropped as stale


def select_batch(pending: collections.deque, epochs: dict, wants: dict, max_batch: int) -> tuple[list, int]:
    """Takes the next batch off `pending` (items (stream, epoch, key, image), oldest first) ->
    (batch of (stream, key, image), frames dropped). `epochs` and `wants` hold each stream's
    current route and latest wanted key. A stream's frames of an older epoch (route) are dropped,
    and so is every frame at or before its `want` except the newest of them: it alone can still be
    the freshest usable frame for some tick."""
    drop = set()
    for stream in {item[0] for item in pending}:
        epoch, want = epochs.get(stream, 0), wants.get(stream, -math.inf)
        mine = [(i, e, k) for i, (st, e, k, _) in enumerate(pending) if st == stream]
        drop |= {i for i, e, _ in mine if e != epoch}
        drop |= set([i for i, e, k in mine if e == epoch and k <= want][:-1])
    if drop:
        kept = [item for i, item in enumerate(pending) if i not in drop]
        pending.clear()
        pending.extend(kept)
    batch = []
    while pending and len(batch) < max_batch:
        stream, _, k, img = pending.popleft()
        batch.append((stream, k, img))
    return batch, len(drop)


def pick_cached(cache: dict[int, torch.Tensor], want: int) -> tuple[int, torch.Tensor] | None:
    """(key, features) of frame `want` in the cache; else of the newest frame before it; else of
    the earliest one (the first ticks of a route); None if the cache is empty. Frames older than
    the one returned are never needed again and are evicted."""
    if not cache:
        return None
    keys = sorted(cache)
    older = [k for k in keys if k <= want]
    k = older[-1] if older else keys[0]
    for old in older[:-1]:
        del cache[old]
    return k, cache[k]


class LargeEncoderProcess:
    """The f_large worker as a child process; features are cached by frame key [ms].

    encoder: the large ViT (its weights are copied to the child once); grid: its patch grid (the
    child returns 2x2-pooled tokens, what the forecaster reads); frame_shape: (3, H, W) uint8.
    Frames go to the child through a ring of shared-memory slots plus a 40-byte message each, so
    submit() is a copy and a small write, with no helper thread to contend with the critical path.
    Results are drained by the caller's thread inside poll()/lookup()/wait_key()/wait_any().
    jit: the child runs f_large as a TorchScript trace (models.traced: bit-identical features).
    """

    def __init__(self, encoder: torch.nn.Module, grid: tuple[int, int], frame_shape: tuple[int, ...],
                 max_batch: int = 8, threads: int = 1, nice: int = 0, start_timeout: float = 120.0,
                 jit: bool = True):
        self.max_batch = max_batch
        self._caches: dict[int, dict[int, torch.Tensor]] = collections.defaultdict(dict)  # by stream
        self._wants: dict[int, float] = collections.defaultdict(lambda: -math.inf)
        self._epochs: dict[int, int] = collections.defaultdict(int)
        self._seq = 0
        self.batch_sizes: list[int] = []
        self.dropped = 0
        self._frames = 0
        self._busy_s = 0.0
        self._closed = False
        self.shape = tuple(int(n) for n in frame_shape)
        self._slot = _SEQ.size + int(np.prod(self.shape))
        ring_dir = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, ring_path = tempfile.mkstemp(prefix="eta-large-", dir=ring_dir)
        self.ring_path = ring_path
        try:
            os.ftruncate(fd, SLOTS * self._slot)
            self._ring = mmap.mmap(fd, SLOTS * self._slot)
        finally:
            os.close(fd)
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
        self._proc = self._in = self._out = None
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "eta_bench.agents.large_worker"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                          close_fds=True)
            self.pid = self._proc.pid
            self._out = Connection(os.dup(self._proc.stdin.fileno()), readable=False)
            self._in = Connection(os.dup(self._proc.stdout.fileno()), writable=False)
            self._proc.stdin.close()
            self._proc.stdout.close()
            init = {"encoder": dataclasses.asdict(encoder.cfg), "depth": len(encoder.blocks),
                    "state": {k: v.detach().cpu().numpy() for k, v in encoder.state_dict().items()},
                    "grid": tuple(grid), "threads": threads, "max_batch": max_batch, "nice": nice,
                    "ring": ring_path, "shape": self.shape, "jit": jit}
            self._out.send_bytes(pickle.dumps(init, protocol=pickle.HIGHEST_PROTOCOL))
            if not self._in.poll(start_timeout):
                raise RuntimeError(f"f_large worker process did not start in {start_timeout:.0f} s")
            ready = pickle.loads(self._in.recv_bytes())
            if ready.get("error"):
                raise RuntimeError(f"f_large worker process failed to start: {ready['error']}")
        except (RuntimeError, OSError, EOFError) as exc:
            self.close()
            raise RuntimeError(str(exc) if isinstance(exc, RuntimeError)
                               else f"f_large worker process failed to start: {exc}") from exc
        finally:
            os.unlink(ring_path)  # both sides hold the mapping; nothing is left behind on a crash

    # --- the parent's side ---
    def reset(self, stream: int = 0) -> None:
        """A new route on `stream`: its frame times restart; results of its old route are
        discarded on arrival."""
        self._epochs[stream] += 1
        self._caches[stream].clear()
        self._wants[stream] = -math.inf

    def submit(self, key: int, image: torch.Tensor, stream: int = 0) -> None:
        if tuple(image.shape) != self.shape or image.dtype != torch.uint8:
            raise ValueError(f"f_large worker takes uint8 frames of shape {self.shape}, "
                             f"got {image.dtype} {tuple(image.shape)}")
        seq, self._seq = self._seq, self._seq + 1
        at = (seq % SLOTS) * self._slot
        self._ring[at:at + _SEQ.size] = _SEQ.pack(-1)  # being written
        self._ring[at + _SEQ.size:at + self._slot] = np.ascontiguousarray(image.numpy()).data.cast("B")
        self._ring[at:at + _SEQ.size] = _SEQ.pack(seq)
        want = self._wants[stream] if self._wants[stream] != -math.inf else -(1 << 62)
        try:
            self._out.send_bytes(_HEADER.pack(stream, self._epochs[stream], key, int(want), seq))
        except OSError as exc:
            raise RuntimeError(f"f_large worker process is gone (exit code {self._proc.poll()})") from exc

    def poll(self) -> None:
        """Takes in whatever results have arrived, without blocking."""
        while self._in.poll(0):
            self._receive()

    def lookup(self, want: int, stream: int = 0) -> tuple[int, torch.Tensor] | None:
        """The features of frame `want`; else the newest frame before it; else the earliest one
        cached (the first ticks of a route); None if nothing is cached yet."""
        self.poll()
        self._wants[stream] = max(self._wants[stream], want)
        return pick_cached(self._caches[stream], want)

    def wait_any(self, timeout: float = 60.0, stream: int = 0) -> None:
        self.poll()
        deadline = time.perf_counter() + timeout
        while not self._caches[stream]:
            self._block(deadline, "produced nothing")

    def wait_key(self, key: int, timeout: float = 60.0, stream: int = 0) -> bool:
        """Block until frame `key` (submitted earlier) is encoded; False if it already was."""
        self._wants[stream] = max(self._wants[stream], key)
        self.poll()
        cache = self._caches[stream]
        if key in cache:
            return False
        deadline = time.perf_counter() + timeout
        while key not in cache:
            self._block(deadline, f"did not encode frame {key} ms")
        return True

    def frames_per_s(self) -> float | None:
        return self._frames / self._busy_s if self._busy_s > 0 else None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for conn in (self._in, self._out):  # EOF (or EPIPE) tells the child to exit
            if conn is not None:
                conn.close()
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._ring.close()

    def _block(self, deadline: float, what: str) -> None:
        left = deadline - time.perf_counter()
        if left <= 0 or not self._in.poll(left):
            rc = self._proc.poll()
            state = f"exited with {rc}" if rc is not None else "still running"
            raise RuntimeError(f"f_large worker process ({state}) {what} in time")
        self._receive()

    def _receive(self) -> None:
        try:
            msg = pickle.loads(self._in.recv_bytes())
        except EOFError as exc:
            raise RuntimeError(f"f_large worker process exited with {self._proc.poll()}") from exc
        if msg.get("error"):
            raise RuntimeError(f"f_large worker process failed: {msg['error']}")
        self.dropped += msg["dropped"]
        if not msg["frames"]:
            return
        self.batch_sizes.append(len(msg["frames"]))
        self._frames += len(msg["frames"])
        self._busy_s += msg["seconds"]
        feats = torch.from_numpy(msg["features"])
        for (stream, epoch, k), f in zip(msg["frames"], feats):
            if epoch == self._epochs[stream]:
                self._caches[stream][k] = f[None]

# --- the child's side -------------------------------------------------------------------------------

def _child(inp: Connection, out: Connection) -> None:
    init = pickle.loads(inp.recv_bytes())
    try:
        from eta_bench.agents.models import EncoderConfig, ViT, pool2x2, traced

        torch.set_num_threads(int(init["threads"]))
        if init.get("nice") and hasattr(os, "nice"):
            os.nice(int(init["nice"]))
        vit = ViT(EncoderConfig(**init["encoder"]), depth=init["depth"]).eval()
        vit.load_state_dict({k: torch.from_numpy(v) for k, v in init["state"].items()})
        grid, max_batch, shape = tuple(init["grid"]), int(init["max_batch"]), tuple(init["shape"])
        if init.get("jit"):
            g = torch.Generator().manual_seed(0)
            vit = traced(vit, torch.randint(0, 256, (1, *shape), dtype=torch.uint8, generator=g))
        slot = _SEQ.size + int(np.prod(shape))
        with open(init["ring"], "r+b") as f:
            ring = mmap.mmap(f.fileno(), SLOTS * slot)
    except Exception as exc:  # reported to the parent, which raises it
        out.send_bytes(pickle.dumps({"error": f"{type(exc).__name__}: {exc}"}))
        return
    out.send_bytes(pickle.dumps({"ready": True, "pid": os.getpid()}))
    pending: collections.deque = collections.deque()
    epochs: dict[int, int] = {}  # each stream's current route
    wants: dict[int, float] = {}  # each stream's latest wanted key in that route
    lost = 0

    def take(raw: bytes) -> None:
        nonlocal lost
        st, e, k, w, seq = _HEADER.unpack(raw)
        at = (seq % SLOTS) * slot
        before = _SEQ.unpack_from(ring, at)[0]
        img = torch.frombuffer(bytearray(ring[at + _SEQ.size:at + slot]), dtype=torch.uint8).view(shape)
        if not before == _SEQ.unpack_from(ring, at)[0] == seq:  # overwritten: the parent ran SLOTS frames ahead
            lost += 1
            return
        if e > epochs.get(st, -1):
            epochs[st], wants[st] = e, -math.inf
        wants[st] = max(wants[st], w)
        pending.append((st, e, k, img))

    with torch.inference_mode():
        while True:
            try:
                if not pending:
                    take(inp.recv_bytes())
                while inp.poll(0):
                    take(inp.recv_bytes())
            except EOFError:
                return
            batch, dropped = select_batch(pending, epochs, wants, max_batch)
            dropped, lost = dropped + lost, 0
            if not batch:
                out.send_bytes(pickle.dumps({"frames": [], "dropped": dropped}))
                continue
            t0 = time.perf_counter()
            feats = pool2x2(vit(torch.stack([img for _, _, img in batch])), grid)
            seconds = time.perf_counter() - t0
            frames = [(st, epochs[st], k) for st, k, _ in batch]
            out.send_bytes(pickle.dumps({"frames": frames, "dropped": dropped,
                                         "features": feats.numpy(), "seconds": seconds},
                                        protocol=pickle.HIGHEST_PROTOCOL))


def main() -> int:
    # fd 1 carries the results; anything printed by libraries goes to stderr instead.
    out_fd, in_fd = os.dup(1), os.dup(0)
    os.dup2(2, 1)
    try:
        _child(Connection(in_fd, writable=False), Connection(out_fd, readable=False))
    except (BrokenPipeError, EOFError):
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
