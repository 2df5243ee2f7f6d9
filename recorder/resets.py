"""Seeded resets whose ROM reload is done ahead, in a child process, so an episode starts at once.

An Atari `env.reset(seed=k)` seeds ALE and reloads the ROM, then resets the game and plays the
no-op start. The reload is 0.1-0.25 s of CPU that holds the GIL (ALE rebuilds its phosphor
palette: three quarters of it, measured with perf), so the window froze between two episodes
and a thread could not hide it. `ResetsAhead` asks a child process (`python -m recorder.resets`,
its own `make_env`) for the ALE state that reload leaves, RNG included, while the episode
before is played (`AtariEnv.loaded_state`); `env.reset(seed=k, options={"loaded_state": it})`
is then that seeded reset without the reload (tests compare the two: emulator and RNG state,
observation, info, and a trajectory with sticky actions). Where the child has no answer in
time (it is starting, it died), the episode gets the ordinary seeded reset.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from datasets.env import AtariEnv, EnvSettings, make_env

REPO = Path(__file__).resolve().parents[1]
WAIT_S = 0.5  # the longest an episode start waits for a reload asked for and not yet answered


class ResetsAhead:
    """A child process that reloads the ROM for the seeds asked for (`ask`), for `reset`."""

    def __init__(self, settings: EnvSettings):
        mine, theirs = socket.socketpair()
        path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
        self._proc: subprocess.Popen | None = subprocess.Popen(
            [sys.executable, "-m", "recorder.resets", str(theirs.fileno()), settings.to_json()],
            pass_fds=(theirs.fileno(),), env={**os.environ, "PYTHONPATH": path}, cwd=REPO,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C in the terminal is the recorder's alone
        )  # fmt: skip
        theirs.close()
        self._conn = Connection(mine.detach())
        self._asked: set[int] = set()  # seeds asked for and not answered yet
        self._ready: dict[int, Any] = {}  # answered: seed -> the state its reload leaves

    def ask(self, seed: int) -> None:
        """Have the reload for `seed` done ahead (in the order asked)."""
        if self._proc is None or seed in self._asked or seed in self._ready:
            return
        try:
            self._conn.send(seed)
            self._asked.add(seed)
        except OSError:
            self.close()

    def reset(self, env: AtariEnv, seed: int) -> tuple[Any, dict[str, Any]]:
        """`env.reset(seed=seed)`: from the reload done ahead when `seed`'s is there (or, asked
        for, comes within WAIT_S), else with the reload."""
        loaded = self._take(seed)
        return env.reset(seed=seed, options=None if loaded is None else {"loaded_state": loaded})

    def _take(self, seed: int) -> Any:
        deadline = time.monotonic() + (WAIT_S if seed in self._asked else 0.0)
        try:
            while self._proc is not None and seed not in self._ready:
                if not self._conn.poll(max(0.0, deadline - time.monotonic())):
                    break
                got, loaded = self._conn.recv()
                self._asked.discard(got)
                self._ready[got] = loaded
        except (OSError, EOFError):
            self.close()
        return self._ready.pop(seed, None)

    def close(self) -> None:
        """Stop the child."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self._conn.close()  # the child reads the end of its socket and exits
        try:
            proc.wait(2)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _serve(fd: int, settings_json: str) -> None:
    """The child: a reload's state for each seed received, until the socket closes."""
    conn = Connection(fd)
    env = make_env(EnvSettings.from_json(settings_json))
    while True:
        try:
            seed = conn.recv()
            conn.send((seed, env.loaded_state(seed)))
        except (EOFError, OSError):
            return


if __name__ == "__main__":
    _serve(int(sys.argv[1]), sys.argv[2])
