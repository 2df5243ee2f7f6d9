"""Write finished episodes in a background thread, so the game window never waits on the disk.

h5py releases the GIL while it compresses and writes, so the game loop keeps drawing frames
while an episode is written (tests measure the longest frame gap during a write).
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable

from datasets.env import EnvSettings
from datasets.format import Episode
from datasets.writer import DemoWriter

# Called in the writer thread after an episode is on disk: (file index, episode).
WrittenCallback = Callable[[int, Episode], None]


class BackgroundWriter:
    """A `DemoWriter` fed through a queue by the game loop; `close()` waits for the queue.

    Opening checks the file (settings must match when appending) in the caller's thread, so
    errors surface before anything is played. A write error is re-raised by the next
    `submit` or by `close`.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        settings: EnvSettings,
        on_written: WrittenCallback | None = None,
    ):
        self.writer = DemoWriter(path, settings)
        self.on_written = on_written
        self.written = 0
        self._pending = 0
        # Held while `pending` changes and `on_written` runs, so a caller that reads
        # `pending` under it (close's `on_wait`) sees each episode either waiting or told.
        self._lock = threading.Lock()
        self._queue: queue.Queue[Episode | None] = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="demo-writer", daemon=True)
        self._thread.start()

    @property
    def appending(self) -> bool:
        return self.writer.appending

    @property
    def pending(self) -> int:
        """Episodes submitted but not yet on disk (nor reported to `on_written`)."""
        return self._pending

    def _run(self) -> None:
        while True:
            ep = self._queue.get()
            if ep is None:
                return
            try:  # the write itself runs outside the lock
                index = None if self._error is not None else self.writer.write(ep)
            except BaseException as e:  # handed to the game loop's thread
                self._error, index = e, None
            with self._lock:
                self._pending -= 1
                if index is not None:
                    self.written += 1
                    if self.on_written is not None:
                        try:
                            self.on_written(index, ep)
                        except BaseException as e:
                            self._error = e

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def submit(self, episode: Episode) -> None:
        """Queue a finished episode for writing; returns at once."""
        self._raise()
        with self._lock:
            self._pending += 1
        self._queue.put(episode)

    def close(self, on_wait: Callable[[int], None] | None = None) -> None:
        """Wait until every submitted episode is on disk, then stop the thread.

        `on_wait(n)` is called first when n > 0 episodes are still to be written, before any
        of their `on_written` calls, so that log lines come in the order things happen.
        """
        if self._thread.is_alive():
            with self._lock:
                if self._pending and on_wait is not None:
                    on_wait(self._pending)
            self._queue.put(None)
            self._thread.join()
        self.writer.close()  # another process may write to the file now
        self._raise()
