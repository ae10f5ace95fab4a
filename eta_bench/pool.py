"""Route workers: processes that each take one route at a time, under a wall-clock limit.

The runner and the collection both drive routes in such workers. A worker that dies or outlives
the limit is killed and replaced, and its route is reported as failed (with why), never lost.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

DIED = "worker process died"


@dataclass
class Slot:
    """One worker process, its end of the pipe and the task it is on."""

    proc: Any
    conn: Any
    task: Any = None  # the key of the task it is on, None when idle
    started: float = 0.0


def context():
    """fork where it exists (workers start in milliseconds), spawn elsewhere."""
    return mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")


def start_worker(ctx, target: Callable, args: tuple) -> Slot:
    """Start target(conn, *args) in a daemonic process, talking over a pipe."""
    parent, child = ctx.Pipe()
    p = ctx.Process(target=target, args=(child, *args), daemon=True)
    p.start()
    child.close()
    return Slot(proc=p, conn=parent)


def stop_worker(s, kill: bool = False) -> None:
    """Stop a worker slot (anything with .proc and .conn): ask it to finish, else kill it."""
    try:
        if not kill and s.proc.is_alive():
            s.conn.send(None)
            s.proc.join(timeout=5)
    except (OSError, BrokenPipeError):
        pass
    if s.proc.is_alive():
        s.proc.kill()
        s.proc.join(timeout=5)


def worker_setup() -> None:
    """First thing in a worker: die with the parent, leave Ctrl-C to it, one torch thread."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import torch

        torch.set_num_threads(1)
    except Exception:
        pass


def die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent dies (even by SIGKILL), so an orphan never
    writes behind a resumed run's back nor keeps a core busy."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def iter_pool(tasks: list[tuple[Any, Any]], start: Callable[[], Slot], workers: int,
              timeout: float) -> Iterator[tuple[Any, Any, str | None]]:
    """Send each (key, message) of tasks to an idle worker; yield (key, reply, None) as replies
    come, or (key, None, why) when the worker died or the task outlived timeout [s] (the worker
    is then replaced). Every worker is stopped when the iteration ends, however it ends."""
    queue = list(tasks)
    slots = [start() for _ in range(min(workers, len(queue)))]
    try:
        while queue or any(s.task is not None for s in slots):
            for s in slots:
                if s.task is None and queue:
                    key, msg = queue.pop(0)
                    s.task, s.started = key, time.monotonic()
                    s.conn.send(msg)
            for i, s in enumerate(slots):
                if s.task is None:
                    continue
                key = s.task
                if s.conn.poll(0.01):
                    try:
                        reply, why = s.conn.recv(), None
                    except (EOFError, OSError):
                        reply, why = None, DIED
                        stop_worker(s, kill=True)
                        slots[i] = start()
                    slots[i].task = None
                    yield key, reply, why
                elif not s.proc.is_alive() or time.monotonic() - s.started > timeout:
                    why = (f"exceeded the per-route wall-clock limit of {timeout:.0f} s"
                           if s.proc.is_alive() else DIED)
                    stop_worker(s, kill=True)
                    slots[i] = start()
                    yield key, None, why
    finally:
        for s in slots:
            stop_worker(s)
