"""Route workers: replies in any order, a dead or hung worker's task reported and replaced,
workers that die with their parent."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eta_bench import pool

ROOT = Path(__file__).resolve().parents[1]


def _echo_worker(conn, tag: str) -> None:
    pool.worker_setup()
    conn.send("ready")  # worker_setup imports torch: seconds on a busy machine
    while True:
        msg = conn.recv()
        if msg is None:
            return
        if msg == "die":
            os._exit(3)
        if msg == "hang":
            time.sleep(3600)
        conn.send(f"{tag}:{msg}:{os.getpid()}")


def test_every_task_is_answered_or_failed_and_bad_workers_are_replaced():
    ctx = pool.context()
    started = []

    def start():
        s = pool.start_worker(ctx, _echo_worker, ("w",))
        assert s.conn.recv() == "ready"
        started.append(s)
        return s

    tasks = [(i, m) for i, m in enumerate(["a", "die", "b", "hang", "c", "d"])]
    got = {k: (reply, why) for k, reply, why in pool.iter_pool(tasks, start, 2, timeout=2.0)}
    assert sorted(got) == list(range(6))
    assert got[1] == (None, pool.DIED)
    assert got[3][0] is None and "wall-clock limit of 2 s" in got[3][1]
    for k, m in ((0, "a"), (2, "b"), (4, "c"), (5, "d")):
        reply, why = got[k]
        assert why is None and reply.startswith(f"w:{m}:")
    # Two workers to start with, one more for each bad task; all of them stopped at the end.
    assert len(started) == 4
    assert not any(s.proc.is_alive() for s in started)


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(c) for c in (task / "children").read_text().split()]
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_route_workers_die_with_the_runner(tmp_path):
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG and /proc are Linux's")
    p = subprocess.Popen([sys.executable, "-m", "eta_bench.cli", "run", "--agent", "cruise",
                          "--suite", "mini", "--workers", "2", "--quiet", "--out",
                          str(tmp_path / "o")], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(kids := _children(p.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(kids) >= 2, "the runner never started its workers"
        os.kill(p.pid, signal.SIGKILL)  # the runner alone: no chance to stop its workers
        p.wait()
        deadline = time.monotonic() + 10
        while any(_alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(k) for k in kids)
    finally:
        if p.poll() is None:
            p.kill()
