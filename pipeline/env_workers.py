"""Environments of one task stepped in worker processes, so that evaluation uses every core.

With ``workers`` processes, slot ``i`` belongs to process ``i % workers``: process 0 is the
evaluating one, the others are workers that answer two batched commands, start episodes (reseed,
reset) and step. The parent sends every worker its command, steps its own share meanwhile, then
reads the answers. Both sides poll briefly before they block, because a process blocked on a
VM's idle core wakes late (measured: 2 blocking workers stepped 10 environments no faster than
one process did). An episode depends only on its env seed (the environment is reseeded before
every reset), so which process plays it changes nothing: a pool with workers gives the same
results as one without (tests/test_evaluate.py). This module imports no torch: a worker starts in under a second.
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from typing import Any

import numpy as np


SPIN_S = 0.005  # poll this long before blocking: a blocked process on a VM's idle core wakes ~1 ms late


def _wait(conn) -> None:
    """Return once ``conn`` has a message: poll for SPIN_S (an evaluation asks every ~2 ms), then block
    (between evaluations, e.g. while IQL trains)."""
    deadline = time.perf_counter() + SPIN_S
    while time.perf_counter() < deadline:
        if conn.poll():
            return
    conn.poll(None)


class EnvWorkerError(RuntimeError):
    """An environment failed inside a worker process; the message holds its traceback."""


def _serve(conn, task: str, slots: list[int], episode_length: int) -> None:
    """A worker's loop: build its environments, then answer commands until ``close``."""
    from pipeline.suites import suite_for

    envs: dict[int, Any] = {}
    try:
        envs = {slot: suite_for(task).make_env(task, slot, episode_length) for slot in slots}
        first = envs[slots[0]]
        conn.send(("ok", (first.obs_dim, first.action_dim)))
        while True:
            _wait(conn)
            command, payload = conn.recv()
            if command == "close":
                break
            if command == "start":
                answer = {}
                for slot, env_seed in payload:
                    envs[slot].reseed(env_seed)
                    answer[slot] = envs[slot].reset()
            else:  # step
                answer = {slot: envs[slot].step(action) for slot, action in payload}
            conn.send(("ok", answer))
    except (KeyboardInterrupt, EOFError):  # Ctrl-C reaches the whole process group (the parent reports it); the parent is gone
        pass
    except Exception:  # noqa: BLE001 - the parent raises it with the worker's traceback
        conn.send(("error", traceback.format_exc()))
    finally:
        for env in envs.values():
            env.close()
        conn.close()


class WorkerEnvs:
    """Environments of ``task`` in worker processes, one per list of slots in ``shares`` (spawned:
    no inherited threads or simulator state). ``send`` a command to every worker, do other work
    (the parent steps a share of its own), then ``receive`` the answers."""

    def __init__(self, task: str, shares: list[list[int]], episode_length: int):
        context = mp.get_context("spawn")
        self._conns, self._procs, self._owner = [], [], {}
        for w, slots in enumerate(shares):
            parent, child = context.Pipe()
            proc = context.Process(target=_serve, args=(child, task, slots, episode_length), daemon=True,
                                   name=f"pearl-env-{task}-{w}")
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
            self._owner.update({slot: w for slot in slots})
        (self.obs_dim, self.action_dim), = {self._receive(conn) for conn in self._conns}
        self._asked: list[int] = []

    def _receive(self, conn) -> Any:
        try:
            _wait(conn)
            status, payload = conn.recv()
        except EOFError:
            raise EnvWorkerError("an environment worker exited without answering (killed?)") from None
        if status == "error":
            raise EnvWorkerError(f"an environment worker failed:\n{payload}")
        return payload

    def send(self, command: str, items: dict[int, Any]) -> None:
        """Send each worker its slots' share of ``items`` (slot -> argument): "start" (env seed) or "step" (action)."""
        shares: dict[int, list] = {}
        for slot, arg in items.items():
            shares.setdefault(self._owner[slot], []).append((slot, arg))
        for w, share in shares.items():
            self._conns[w].send((command, share))
        self._asked = list(shares)

    def receive(self) -> dict[int, Any]:
        """The answers to the last ``send``: slot -> first observation or Step."""
        answer: dict[int, Any] = {}
        for w in self._asked:
            answer.update(self._receive(self._conns[w]))
        self._asked = []
        return answer

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
        for conn in self._conns:
            conn.close()
