"""A real X server for tests: Xvfb on a free display, XTEST keys through xdotool, screenshots.

`XServer` starts `Xvfb -displayfd` (the server picks a free display number itself) with its
framebuffer in a file (`-fbdir`), so a screenshot is a read of that file (XWD format).
`Recorder` runs `dqfd record` as a subprocess on that display and collects its log lines.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import queue
import shutil
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SCREEN = (1024, 768)


def real_time(proc: subprocess.Popen) -> None:
    """Undo an inherited `nice` where allowed (root): a game loop paced at 60 frames/s needs
    its few milliseconds a frame on time, even while a niced test run shares the machine."""
    try:
        os.setpriority(os.PRIO_PROCESS, proc.pid, 0)
    except (PermissionError, ProcessLookupError):
        pass


def missing_tools() -> list[str]:
    """The programs these tests need that are not installed."""
    return [t for t in ("Xvfb", "xdotool") if shutil.which(t) is None]


class XServer:
    """Xvfb with one 1024x768x24 screen; `display` is its ":N". `args` go to Xvfb too
    (`-extension MIT-SHM`: a server without shared memory, as over a network)."""

    def __init__(self, fbdir: Path, size: tuple[int, int] = SCREEN, args: tuple[str, ...] = ()):
        self.fbdir = Path(fbdir)
        self.fbdir.mkdir(parents=True, exist_ok=True)
        read, write = os.pipe()
        self.proc = subprocess.Popen(
            ["Xvfb", "-displayfd", str(write), "-screen", "0", f"{size[0]}x{size[1]}x24",
             "-fbdir", str(self.fbdir), "-nolisten", "tcp", "-noreset", *args],
            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(write)
        real_time(self.proc)
        with os.fdopen(read) as f:
            number = f.readline().strip()
        if not number:
            self.proc.kill()
            raise RuntimeError("Xvfb did not start")
        self.display = f":{number}"
        self.env = {**os.environ, "DISPLAY": self.display}
        self.env.pop("SDL_VIDEODRIVER", None)  # the Makefile's dummy driver: not here
        self.env.pop("WAYLAND_DISPLAY", None)

    def xdotool(self, *args: str) -> str:
        out = subprocess.run(
            ["xdotool", *args], env=self.env, capture_output=True, text=True, timeout=10
        )
        return out.stdout.strip()

    def find_window(self, title: str, timeout: float = 30.0) -> int:
        """The id of the first window whose name starts with `title`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for wid in self.xdotool("search", "--classname", ".").split():
                if self.xdotool("getwindowname", wid).startswith(title):
                    return int(wid)
            time.sleep(0.1)
        raise TimeoutError(f"no window named {title!r} within {timeout} s")

    def geometry(self, window: int) -> tuple[int, int, int, int]:
        """(x, y, width, height) of a window on the screen."""
        out = self.xdotool("getwindowgeometry", "--shell", str(window))
        values = dict(line.split("=") for line in out.splitlines())
        return tuple(int(values[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))

    def root(self) -> int:
        return int(self.xdotool("search", "--maxdepth", "0", "--name", "").split()[0])

    def screenshot(self) -> np.ndarray:
        """The whole screen as (height, width, 3) RGB uint8, from the XWD framebuffer file."""
        data = (self.fbdir / "Xvfb_screen0").read_bytes()
        header = struct.unpack(">25I", data[:100])
        size, width, height, bpp, stride, ncolors = (
            header[0], header[4], header[5], header[11], header[12], header[19]
        )  # fmt: skip
        if bpp != 32 or header[7] != 0:
            raise ValueError(f"unexpected XWD layout: {bpp} bits per pixel, order {header[7]}")
        start = size + 12 * ncolors
        pixels = np.frombuffer(data, np.uint8, stride * height, start).reshape(height, -1, 4)
        return pixels[:, :width, 2::-1].copy()  # B, G, R, X -> R, G, B

    def close_window(self, window: int) -> None:
        """Ask a window to close as a window manager's close button does (WM_DELETE_WINDOW)."""
        x11 = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
        x11.XOpenDisplay.restype = ctypes.c_void_p
        x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
        x11.XInternAtom.restype = ctypes.c_ulong
        x11.XInternAtom.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int]
        x11.XSendEvent.argtypes = [
            ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int, ctypes.c_long, ctypes.c_void_p
        ]
        x11.XFlush.argtypes = x11.XCloseDisplay.argtypes = [ctypes.c_void_p]

        class ClientMessage(ctypes.Structure):
            _fields_ = [
                ("type", ctypes.c_int), ("serial", ctypes.c_ulong), ("send_event", ctypes.c_int),
                ("display", ctypes.c_void_p), ("window", ctypes.c_ulong),
                ("message_type", ctypes.c_ulong), ("format", ctypes.c_int),
                ("data", ctypes.c_long * 5), ("pad", ctypes.c_long * 12),
            ]  # fmt: skip

        dpy = x11.XOpenDisplay(self.display.encode())
        if not dpy:
            raise RuntimeError(f"cannot open {self.display}")
        try:
            client_message = 33  # the X event type
            event = ClientMessage(type=client_message, window=window, format=32, display=dpy)
            event.message_type = x11.XInternAtom(dpy, b"WM_PROTOCOLS", 0)
            event.data[0] = x11.XInternAtom(dpy, b"WM_DELETE_WINDOW", 0)
            x11.XSendEvent(dpy, window, 0, 0, ctypes.byref(event))
            x11.XFlush(dpy)
        finally:
            x11.XCloseDisplay(dpy)

    def destroy_window(self, window: int) -> None:
        """Destroy a window from another client (XDestroyWindow), as a crashed window manager
        or `xkill`-like tool may: its owner gets X errors (BadWindow, BadDrawable)."""
        x11 = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
        x11.XOpenDisplay.restype = ctypes.c_void_p
        x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
        x11.XDestroyWindow.argtypes = [ctypes.c_void_p, ctypes.c_ulong]
        x11.XFlush.argtypes = x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
        dpy = x11.XOpenDisplay(self.display.encode())
        if not dpy:
            raise RuntimeError(f"cannot open {self.display}")
        try:
            x11.XDestroyWindow(dpy, window)
            x11.XFlush(dpy)
        finally:
            x11.XCloseDisplay(dpy)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class Recorder:
    """`dqfd record ARGS` (or `dqfd COMMAND ARGS`) on an X server, its stdout collected line by
    line."""

    def __init__(self, x: XServer, *args: str, command: str = "record"):
        env = {**x.env, "SDL_AUDIODRIVER": "dummy", "PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cli", command, *args],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        real_time(self.proc)
        self.lines: list[str] = []
        self._new: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._new.put(line.rstrip("\n"))
        self._new.put(None)

    def wait_for(self, prefix: str, timeout: float = 30.0) -> str:
        """Block until a log line starting with `prefix` (a new one) is printed."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._new.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise TimeoutError(f"no line {prefix!r} in {timeout} s: {self.lines}") from None
            if line is None:
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""
                raise EOFError(f"recorder ended before {prefix!r}: {self.lines} {err}")
            self.lines.append(line)
            if line.startswith(prefix):
                return line

    def finish(self, timeout: float = 30.0) -> int:
        """Wait for the recorder to exit (reading the rest of its log); its exit code."""
        code = self.proc.wait(timeout)
        while (line := self._new.get(timeout=timeout)) is not None:
            self.lines.append(line)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
