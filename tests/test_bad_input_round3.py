"""Bad input, round 3 (issue 25): bombs, paths, signals, values, resources and options, each
tried as a hostile or careless user would. Every case ends in one line naming what is wrong,
a non-zero exit, no traceback, and every input (and existing output) unchanged."""

from __future__ import annotations

import io
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tarfile
import time
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO, write_demos
from importer_fixtures import atari_head_trial, png
from synthetic import synthetic_episode, write_synthetic
from test_bad_input import copy_and_edit, replace, sha256

from cli import main
from datasets.env import settings_for
from datasets.format import Episode

TRIAL = "100_RZ_3592991_Aug-24-11-44-38"
LIMIT = 2 * 2**30  # the address space a bomb's command runs in: far below what a bomb takes


# --- helpers ---------------------------------------------------------------------------------
def cli(*args: str, **env: str) -> tuple[int, str, str]:
    """`dqfd ARGS` in this process: exit code, stdout, stderr."""
    result = CliRunner().invoke(main, list(args), env={"COLUMNS": "200", **env})
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result.exit_code, result.stdout, result.stderr


def proc_cli(*args: str, limit: int | None = None, timeout: float = 60) -> tuple[int, str, str]:
    """`dqfd ARGS` in a process of its own, under an address space of `limit` bytes."""

    def cap() -> None:
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    p = subprocess.run([sys.executable, "-m", "cli", *args], cwd=REPO, capture_output=True,
                       text=True, timeout=timeout, preexec_fn=cap,
                       env={**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1"})  # fmt: skip
    return p.returncode, p.stdout, p.stderr


def one_error(code: int, out: str, err: str, pattern: str) -> str:
    """The one `Error:` line of a failed command, matching `pattern`; no traceback anywhere."""
    assert code not in (0, None), (out, err)
    assert "Traceback" not in out + err, err
    errors = [line for line in err.splitlines() if line.startswith("Error")]
    assert len(errors) == 1, err
    assert re.search(pattern, errors[0]), errors[0]
    return errors[0]


def hashes(*paths: Path) -> dict[Path, str | None]:
    return {p: sha256(p) for p in paths}


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    eps = [synthetic_episode(40, seed=s, rewards=[1.0] * 40) for s in range(2)]
    return write_synthetic(tmp_path_factory.mktemp("honest") / "demos.h5", eps)


@pytest.fixture(scope="module")
def screens() -> list[np.ndarray]:
    """Nine Atari-sized RGB screens (their content does not matter to these tests)."""
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (210, 160, 3), dtype=np.uint8) for _ in range(9)]


def trial(folder: Path, screens: list[np.ndarray], archive: bool = True) -> Path:
    rows = [(f"RZ_3592991_{i + 1}", 0, 0, 50, i % 2, 3, "null") for i in range(len(screens))]
    return atari_head_trial(folder, TRIAL, rows, screens, archive=archive)


def zeros_deflated(n_blocks: int, block: int = 2**24) -> bytes:
    """A zlib stream of n_blocks * block zero bytes, made without holding them (every block
    after the first compresses to the same bytes after a full flush)."""
    zero = bytes(block)
    c = zlib.compressobj(9)
    first = c.compress(zero) + c.flush(zlib.Z_FULL_FLUSH)
    middle = c.compress(zero) + c.flush(zlib.Z_FULL_FLUSH)
    last = c.compress(zero) + c.flush()
    adler = 1
    for _ in range(n_blocks):
        adler = zlib.adler32(zero, adler)
    return first + middle * (n_blocks - 2) + last[:-4] + adler.to_bytes(4, "big")


# --- bombs -------------------------------------------------------------------------------------
class TestBombs:
    """Refused from metadata before the memory is taken: each runs under a 2 GB address space,
    so a command that took what the bomb declares would die of MemoryError instead."""

    def test_dataset_declaring_10_to_the_12_elements(self, honest: Path, tmp_path: Path) -> None:
        def bomb(f: h5py.File) -> None:  # every column and the length agree on 10^12 steps
            g = f["episode_0"]
            for key in ("actions", "rewards", "log_rewards", "terminations", "truncations",
                        "lives"):  # fmt: skip
                dtype = g[key].dtype
                del g[key]
                g.create_dataset(key, shape=(10**12,), dtype=dtype, chunks=(2**20,),
                                 fletcher32=True)  # fmt: skip

        path = copy_and_edit(honest, tmp_path, bomb)
        before = hashes(path)
        for flags in ([], ["--quick"]):
            code, out, err = proc_cli("inspect", str(path), *flags, limit=LIMIT)
            assert code == 1 and "Traceback" not in err and "MemoryError" not in err, err
            line = next(x for x in err.splitlines() if x.startswith("Error"))
            assert re.search(r"episode_0: actions: .*(declares shape \(1000000000000,\)|shape "
                             r"\(1000000000000,\), the row says \(40,\))", line), line  # fmt: skip
        code, out, err = proc_cli("export", "minari", str(path), "--dataset-id", "dqfd/bomb-v0",
                                  "--root", str(tmp_path / "m"), limit=LIMIT)  # fmt: skip
        one_error(
            code,
            out,
            err,
            r"episode_0: actions: declares shape \(1000000000000,\) "
            r"\(1,000,000,000,000 values\) but holds 0 of its 953,675 chunks.*not exporting",
        )
        assert hashes(path) == before and not (tmp_path / "m" / "dqfd").exists()

    def test_frames_chunk_that_inflates_to_gigabytes(self, honest: Path, tmp_path: Path) -> None:
        rows = 2**31 // (84 * 84)  # one chunk: 2 GB of zeros, 2 MB in the file

        def bomb(f: h5py.File) -> None:
            g = f["episode_0"]
            del g["observations"]
            d = g.create_dataset(
                "observations", shape=(41, 84, 84), maxshape=(None, 84, 84), dtype=np.uint8,
                chunks=(rows, 84, 84), compression="gzip",
            )  # fmt: skip
            d.id.write_direct_chunk((0, 0, 0), zeros_deflated(rows * 84 * 84 // 2**24 + 1))

        path = copy_and_edit(honest, tmp_path, bomb)
        before = hashes(path)
        video = tmp_path / "ep.gif"
        for flags in ([], ["--quick", "--video", str(video), "--episode", "0"]):
            code, out, err = proc_cli("inspect", str(path), *flags, limit=LIMIT)
            one_error(
                code,
                out,
                err,
                r"episode_0(: |/)observations: chunks of 2048 MiB, beyond the "
                r"16 MiB this tool inflates at once \(a decompression bomb\?\)",
            )
        assert hashes(path) == before and not video.exists()
        assert listing(tmp_path) == ["demos.h5"]

    def test_atari_head_pngs_that_inflate_to_gigabytes(
        self, screens: list[np.ndarray], tmp_path: Path
    ) -> None:
        label = trial(tmp_path / "breakout", screens)
        archive = label.with_name(f"{TRIAL}.tar.bz2")
        w = h = 30000  # 2.7 GB of pixels, in a PNG of 2.6 MB

        def chunk(kind: bytes, data: bytes) -> bytes:
            body = kind + data
            return len(data).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")

        ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
        idat = zeros_deflated(-(-h * (1 + 3 * w) // 2**24))
        bomb = (
            png(screens[0])[:8] + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
        )
        with tarfile.open(archive, "w:bz2") as tar:  # frame 1 is the bomb, the rest are honest
            for i, screen in enumerate(screens):
                data = bomb if i == 0 else png(screen)
                info = tarfile.TarInfo(f"{TRIAL}/RZ_3592991_{i + 1}.png")
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
        out = tmp_path / "human.h5"
        write_synthetic(out, [synthetic_episode(5)], settings_for("breakout", noop_max=0))
        before = hashes(label, archive, out)
        code, stdout, err = proc_cli("import", "atari-head", str(label), "--game", "breakout",
                                     "--out", str(out), limit=LIMIT)  # fmt: skip
        one_error(
            code,
            stdout,
            err,
            r"RZ_3592991_1.png: (screen is 30000x30000, expected an "
            r"Atari screen of 160x210|[\d,]+ bytes, more than an Atari screen)",
        )
        assert hashes(label, archive, out) == before
        assert not [p for p in out.parent.iterdir() if ".importing-" in p.name]

    def test_oversized_png_file_is_not_read(
        self, screens: list[np.ndarray], tmp_path: Path
    ) -> None:
        label = trial(tmp_path / "breakout", screens, archive=False)
        big = label.with_suffix("") / "RZ_3592991_1.png"
        with open(big, "r+b") as f:
            f.truncate(2**34)  # 16 GB, sparse: reading it would take them
        out = tmp_path / "human.h5"
        code, stdout, err = proc_cli("import", "atari-head", str(label), "--game", "breakout",
                                     "--out", str(out), limit=LIMIT)  # fmt: skip
        one_error(
            code,
            stdout,
            err,
            r"RZ_3592991_1.png: 17,179,869,184 bytes, more than an "
            r"Atari screen's PNG can take \(1,048,576\); not read",
        )
        assert not out.exists()


# --- paths -------------------------------------------------------------------------------------
class TestPaths:
    """Outputs that are not plain writable files are refused before any work, naming the
    option; the file a link points to, and the link itself, stay as they were."""

    @pytest.fixture
    def setup(self, tmp_path: Path, screens: list[np.ndarray], honest: Path) -> dict[str, Path]:
        label = trial(tmp_path / "breakout", screens)
        notes = tmp_path / "notes.txt"
        notes.write_text("my notes\n")
        demos = tmp_path / "demos.h5"
        shutil.copy(honest, demos)
        return {"label": label, "notes": notes, "demos": demos}

    def outputs(self, tmp_path: Path, setup: dict[str, Path]) -> dict[str, tuple[Path, str]]:
        """case: (output path, what the line says)"""
        link = tmp_path / "link.h5"
        link.symlink_to(setup["notes"])
        demo_link = tmp_path / "demo-link.h5"
        demo_link.symlink_to(setup["demos"])
        fifo = tmp_path / "fifo.h5"
        os.mkfifo(fifo)
        ro = tmp_path / "ro.h5"
        shutil.copy(setup["demos"], ro)
        ro.chmod(0o444)
        return {
            "symlink to another file": (
                link,
                rf"is a symbolic link \(to {setup['notes']}\); "
                "name the file itself",
            ),  # fmt: skip
            "symlink to a demo file": (demo_link, r"is a symbolic link"),
            "fifo": (fifo, r"is a FIFO \(named pipe\), not a demo file"),
            "read-only file": (ro, r"the file is read-only, so nothing could be saved to it"),
            "newline in the name": (tmp_path / "a\nb.h5", r"the name has control characters"),
            "escape in the name": (tmp_path / "a\x1b[2Jb.h5", r"the name has control characters"),
            "a folder": (tmp_path, r"is a directory"),
        }

    def test_import_out(self, tmp_path: Path, setup: dict[str, Path]) -> None:
        for case, (out, words) in self.outputs(tmp_path, setup).items():
            before = hashes(*setup.values(), out)
            files = listing(tmp_path)
            code, stdout, err = cli("import", "atari-head", str(setup["label"]), "--game",
                                    "breakout", "--out", str(out))  # fmt: skip
            line = one_error(code, stdout, err, rf"^Error: (--out \S.*: |Invalid value for "
                             rf"'--out': .*){words}")  # fmt: skip
            assert "\n" not in line and "\x1b" not in line, case
            assert hashes(*setup.values(), out) == before and listing(tmp_path) == files, case
            assert out.is_symlink() == ("symlink" in case), case

    def test_inspect_video_and_plot(self, tmp_path: Path, setup: dict[str, Path]) -> None:
        link = tmp_path / "v.gif"
        link.symlink_to(setup["notes"])
        fifo = tmp_path / "f.gif"
        os.mkfifo(fifo)
        cases = [(["--video", str(link), "--episode", "0"], r"--video .*v.gif: is a symbolic link"),
                 (["--video", str(fifo), "--episode", "0"], r"--video .*f.gif: is a FIFO"),
                 (["--plot", str(link)], r"--plot .*v.gif: is a symbolic link"),
                 (["--plot", str(tmp_path / "p\n.png")], r"--plot .*p\\n.png: the name has "
                  "control characters")]  # fmt: skip
        for flags, words in cases:
            before = hashes(*setup.values())
            one_error(*cli("inspect", str(setup["demos"]), *flags), words)
            assert hashes(*setup.values()) == before and fifo.exists() and link.is_symlink()

    def test_record_out_symlink(self, tmp_path: Path, setup: dict[str, Path]) -> None:
        link = tmp_path / "link.h5"
        link.symlink_to(setup["notes"])
        before = hashes(setup["notes"])
        one_error(*cli("record", "--game", "CartPole-v1", "--policy", "random", "--headless",
                       "--out", str(link)), r"--out .*link.h5: is a symbolic link")  # fmt: skip
        assert hashes(setup["notes"]) == before and link.is_symlink()

    def test_folder_without_write_permission(self, tmp_path: Path, setup: dict[str, Path]) -> None:
        from test_contract import unwritable_folder

        folder = unwritable_folder(tmp_path)
        out = folder / "x.h5"
        one_error(*cli("import", "atari-head", str(setup["label"]), "--game", "breakout",
                       "--out", str(out)), r"--out .*x.h5: cannot create it: the folder .* is "
                  "not writable")  # fmt: skip
        assert not out.exists()

    def test_read_only_mount(self, tmp_path: Path, setup: dict[str, Path]) -> None:
        mnt = tmp_path / "ro"
        mnt.mkdir()
        shutil.copy(setup["demos"], mnt / "demos.h5")
        try:
            subprocess.run(["mount", "--bind", "-o", "ro", str(mnt), str(mnt)], check=True,
                           capture_output=True, timeout=10)  # fmt: skip
        except (OSError, subprocess.SubprocessError):
            pytest.skip("a read-only bind mount needs root and mount(8)")
        try:
            before = hashes(mnt / "demos.h5")
            for out in (mnt / "demos.h5", mnt / "new.h5"):
                one_error(*cli("import", "atari-head", str(setup["label"]), "--game", "breakout",
                               "--out", str(out)), r"--out .*: (the file is read-only|cannot "
                          "create it: the folder .* is not writable)")  # fmt: skip
            one_error(*cli("inspect", str(setup["demos"]), "--video", str(mnt / "v.gif"),
                           "--episode", "0"), r"--video .*v.gif: cannot write the video here "
                      r"\(Read-only file system\)")  # fmt: skip
            assert hashes(mnt / "demos.h5") == before and listing(mnt) == ["demos.h5"]
        finally:
            subprocess.run(["umount", str(mnt)], check=False, timeout=10)

    def test_fifo_as_input(self, tmp_path: Path) -> None:
        fifo = tmp_path / "in.h5"
        os.mkfifo(fifo)
        one_error(*cli("inspect", str(fifo)), r"in.h5: is a FIFO \(named pipe\)")


# --- signals -----------------------------------------------------------------------------------
def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cli", *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip


def wait_for(condition, timeout: float = 60) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the command did not start its work"
        time.sleep(0.02)


SIGNALS = {"SIGINT": (signal.SIGINT, 130, "interrupted"), "SIGTERM": (signal.SIGTERM, 143,
           "terminated"), "SIGKILL": (signal.SIGKILL, -9, None)}  # fmt: skip


class TestSignals:
    """A signal mid-work: one line (none for SIGKILL), inputs unchanged, and no half output
    under the final name (a temporary one is removed, or cleared by the next run)."""

    @pytest.mark.parametrize("sig", list(SIGNALS))
    def test_import(
        self, sig: str, tmp_path: Path, screens: list[np.ndarray], honest: Path
    ) -> None:
        label = trial(tmp_path / "breakout", screens)
        fifo = tmp_path / "frames.tar.bz2"  # the frames never come: the import waits on them
        os.mkfifo(fifo)
        out = tmp_path / "human.h5"
        write_synthetic(out, [synthetic_episode(5)], settings_for("breakout", noop_max=0))
        before = hashes(label, out)
        p = start("import", "atari-head", str(label), "--game", "breakout", "--out", str(out),
                  "--frames", str(fifo))  # fmt: skip
        wait_for(lambda: any(".importing-" in n for n in listing(tmp_path)))
        time.sleep(0.2)
        signum, code, word = SIGNALS[sig]
        p.send_signal(signum)
        _, err = p.communicate(timeout=30)
        assert p.returncode == code and "Traceback" not in err, err
        if word:
            assert err.splitlines()[-1] == (f"{word}: {out} is unchanged (an import changes it "
                                            "only when it completes)")  # fmt: skip
        assert hashes(label, out) == before
        left = [n for n in listing(tmp_path) if ".importing-" in n]
        kept = [f"..human.h5.importing-{p.pid}.h5.dqfd-lock", f".human.h5.importing-{p.pid}.h5"]
        assert left == (kept if sig == "SIGKILL" else [])  # the temporary file and its lock
        code, _, err = cli("import", "atari-head", str(label), "--game", "breakout",
                           "--out", str(out))  # fmt: skip
        assert code == 0, err  # the rerun imports, and clears what the killed one left
        assert not [n for n in listing(tmp_path) if ".importing-" in n]

    def test_ctrl_c_inside_an_h5py_callback_is_a_ctrl_c(self) -> None:
        # h5py wraps a KeyboardInterrupt raised in its attribute callbacks in a SystemError;
        # the signal landing there (measured once in 3 CI runs) must read as Ctrl-C all the same
        import click

        from cli import interrupt_exits

        @click.command()
        @interrupt_exits(lambda kw: "nothing was written")
        def wrapped() -> None:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as e:
                raise SystemError("returned a result with an exception set") from e

        result = CliRunner().invoke(wrapped, [])
        assert result.exit_code == 130 and "Traceback" not in result.output
        assert result.output.strip().splitlines() == ["interrupted: nothing was written"]

    def test_a_swallowed_signal_is_raised_again_and_not_printed(self, capsys) -> None:
        # a signal whose exception Python swallows (raised in a weakref callback) is kept:
        # raise_pending raises it at the next episode, and the swallowing prints nothing
        import signal
        import types

        from cli_support import raise_pending
        from cli_support import sigterm_interrupts as _sigterm_interrupts

        with _sigterm_interrupts():
            raise_pending()  # nothing received: nothing raised
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)
            swallowed = types.SimpleNamespace(exc_value=KeyboardInterrupt(), exc_type=None,
                                              exc_traceback=None, err_msg=None, object=None)
            sys.unraisablehook(swallowed)  # what Python calls with the swallowed exception
            with pytest.raises(KeyboardInterrupt):
                raise_pending()
        raise_pending()  # cleared on leaving
        assert capsys.readouterr().err == ""

    @pytest.mark.parametrize("sig", list(SIGNALS))
    def test_export_minari(self, sig: str, tmp_path: Path) -> None:
        eps = [synthetic_episode(300, seed=s) for s in range(12)]
        demos = write_synthetic(tmp_path / "demos.h5", eps)
        root = tmp_path / "minari"
        before = hashes(demos)
        p = start(
            "export", "minari", str(demos), "--dataset-id", "dqfd/bomb-v0", "--root", str(root)
        )
        assert p.stderr is not None
        line = p.stderr.readline()
        assert line.startswith("  episode 0:"), line
        signum, code, word = SIGNALS[sig]
        p.send_signal(signum)
        _, err = p.communicate(timeout=60)
        assert p.returncode == code and "Traceback" not in err, err
        if word:
            said = f"{demos} is unchanged; no Minari dataset dqfd/bomb-v0 was made (the partial"
            assert err.splitlines()[-1] == f"{word}: {said} one is removed)"
        assert hashes(demos) == before and not (root / "dqfd" / "bomb-v0").exists()
        staged = [n for n in listing(root) if n.startswith(".dqfd-export-")]
        assert staged == ([] if word else [n for n in staged if f"-{p.pid}-" in n])
        if not word:  # a rerun clears the staging folder a SIGKILL left
            code, _, err = cli("export", "minari", str(demos), "--dataset-id", "dqfd/again-v0",
                               "--root", str(root))  # fmt: skip
            assert code == 0, err
            assert not [n for n in listing(root) if n.startswith(".dqfd-export-")]

    @pytest.mark.parametrize("sig", list(SIGNALS))
    def test_inspect_replay_video(self, sig: str, tmp_path: Path) -> None:
        demos = write_synthetic(tmp_path / "demos.h5", [synthetic_episode(1500, seed=1)])
        video = tmp_path / "ep.gif"
        before = hashes(demos)
        p = start("inspect", str(demos), "--replay", "--video", str(video), "--episode", "0")
        wait_for(lambda: any(".ep.gif.writing-" in n for n in listing(tmp_path)))
        signum, code, word = SIGNALS[sig]
        p.send_signal(signum)
        _, err = p.communicate(timeout=30)
        assert p.returncode == code and "Traceback" not in err, err
        if word:
            assert err.splitlines()[-1] == (f"{word}: {demos} is unchanged; no half-written "
                                            "--plot or --video is kept")  # fmt: skip
        assert hashes(demos) == before and not video.exists()
        left = [n for n in listing(tmp_path) if ".writing-" in n]
        assert left == ([f".ep.gif.writing-{p.pid}.gif"] if not word else [])

    def test_inspect_of_a_file_being_recorded_into(self, tmp_path: Path) -> None:
        out = tmp_path / "rec.h5"
        p = start("record", "--game", "CartPole-v1", "--policy", "random", "--headless",
                  "--episodes", "100000", "--out", str(out))  # fmt: skip
        try:
            wait_for(lambda: out.exists() and out.stat().st_size > 20000)
            code, stdout, err = cli("inspect", str(out), "--quick")
            assert code == 0 and "Traceback" not in err, err
            assert err.splitlines()[0] == (
                f"Warning: {out}: pid {p.pid} is recording into this "
                "file; shown are the episodes it had finished writing"
            )
            p.kill()
            p.communicate(timeout=30)
            code, stdout, err = cli("inspect", str(out))  # every episode saved before the kill
            assert code == 0 and "Validation: OK" in stdout, err
        finally:
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=30)


# --- values ------------------------------------------------------------------------------------
def cartpole(path: Path, steps: int = 10) -> Path:
    return write_demos(path, "CartPole-v1", 1, max_steps=steps)


class TestValues:
    def test_nan_and_infinity_in_vector_observations(self, tmp_path: Path) -> None:
        for bad in (np.nan, np.inf):
            path = cartpole(tmp_path / f"cp-{bad}.h5")
            with h5py.File(path, "a") as f:
                f["episode_0/observations"][3, 1] = bad
            before = hashes(path)
            one_error(*cli("inspect", str(path)), r"episode_0: observations: non-finite values")
            code, out, err = cli("export", "minari", str(path), "--dataset-id", "dqfd/cp-v0",
                                 "--root", str(tmp_path / "m"))  # fmt: skip
            one_error(code, out, err, r"observations: non-finite values .*not exporting")
            assert hashes(path) == before and not (tmp_path / "m" / "dqfd").exists()

    def test_writer_refuses_non_finite_observations(self, tmp_path: Path) -> None:
        from datasets.writer import DemoWriter

        ep = Episode(observations=np.zeros((3, 4), np.float32), actions=np.zeros(2, np.int32),
                     rewards=np.zeros(2, np.float32), terminations=np.array([False, True]),
                     truncations=np.zeros(2, bool), lives=np.zeros(2, np.int32), seed=0,
                     source="policy:test", end_reason="game_over")  # fmt: skip
        ep.observations[2, 0] = np.inf
        words = r"observations contain NaN or infinity \(first in row 2\)"
        with DemoWriter(tmp_path / "x.h5", settings_for("CartPole-v1")) as w:
            with pytest.raises(ValueError, match=words):
                w.write(ep)

    def test_rewards_at_float64_limits(self, tmp_path: Path, screens: list[np.ndarray]) -> None:
        for value in ("1.7976931348623157e308", "-1.7976931348623157e308", "inf", "nan"):
            rows = [(f"RZ_3592991_{i + 1}", 0, 0, 50, value if i == 2 else 0, 3, "null")
                    for i in range(len(screens))]  # fmt: skip
            label = atari_head_trial(tmp_path / "breakout", TRIAL, rows, screens)
            out = tmp_path / "h.h5"
            before = hashes(label)
            one_error(*cli("import", "atari-head", str(label), "--game", "breakout", "--out",
                           str(out)), rf"{TRIAL}.txt:4: unclipped_reward '{value}' is (beyond a "
                      r"float32|not finite|not a number)")  # fmt: skip
            assert hashes(label) == before and not out.exists()

    def test_float32_max_rewards_in_a_file(self, honest: Path, tmp_path: Path) -> None:
        big = np.finfo(np.float32).max

        def edit(f: h5py.File) -> None:
            replace(f, "episode_0/rewards", np.full(40, big, np.float32))

        path = copy_and_edit(honest, tmp_path, edit)
        before = hashes(path)
        code, out, err = cli("inspect", str(path))
        assert "Traceback" not in err and code == 1
        assert "episode_0: score: attribute says 40, the rewards sum to 1.36113e+40" in err
        assert hashes(path) == before

    def test_action_outside_the_action_space(self, honest: Path, tmp_path: Path) -> None:
        path = copy_and_edit(honest, tmp_path, lambda f: f["episode_1/actions"].__setitem__(
            7, 18))  # fmt: skip
        before = hashes(path)
        one_error(*cli("inspect", str(path)), r"episode_1: actions: 1 out of range 0..17 \(first "
                  r"at step 7: 18\)")  # fmt: skip
        assert hashes(path) == before

    def test_action_outside_the_ale_set_in_an_import(
        self, tmp_path: Path, screens: list[np.ndarray]
    ) -> None:
        rows = [(f"RZ_3592991_{i + 1}", 0, 0, 50, 0, 18 if i == 4 else 3, "null")
                for i in range(len(screens))]  # fmt: skip
        label = atari_head_trial(tmp_path / "breakout", TRIAL, rows, screens)
        one_error(*cli("import", "atari-head", str(label), "--game", "breakout", "--out",
                       str(tmp_path / "h.h5")), r"\.txt:6: action 18 is not one of the 18 ALE "
                  r"actions \(0-17\)")  # fmt: skip

    def test_episode_of_one_step_is_a_valid_episode(self, tmp_path: Path) -> None:
        path = write_synthetic(tmp_path / "one.h5", [synthetic_episode(1)])
        code, out, err = cli("inspect", str(path))
        assert code == 0 and "Validation: OK" in out and err == "", err
        code, out, err = cli("export", "minari", str(path), "--dataset-id", "dqfd/one-v0", "--root",
                             str(tmp_path / "m"))  # fmt: skip
        assert code == 0, err

    def test_episode_of_2_to_the_31_steps_declared(self, honest: Path, tmp_path: Path) -> None:
        path = copy_and_edit(honest, tmp_path, lambda f: f["episode_0"].attrs.__setitem__(
            "length", 2**31))  # fmt: skip
        one_error(*cli("inspect", str(path)), r"episode_0: length: attribute says 2147483648, "
                  "the datasets have 40 steps")  # fmt: skip

        def declared(f: h5py.File) -> None:  # and every dataset too, without the data
            g = f["episode_0"]
            for key in list(g.keys()):
                d = g[key]
                shape = (2**31 + (key == "observations"), *d.shape[1:])
                dtype, chunks = d.dtype, d.chunks
                del g[key]
                g.create_dataset(key, shape=shape, dtype=dtype, chunks=chunks, fletcher32=True)
            g.attrs["length"] = 2**31

        other = tmp_path / "b"
        other.mkdir()
        path = copy_and_edit(honest, other, declared)
        before = hashes(path)
        code, out, err = proc_cli("inspect", str(path), limit=LIMIT)
        assert code == 1 and "Traceback" not in err
        assert re.search(r"episode_0: actions: declares shape \(2147483648,\)", err), err
        assert hashes(path) == before


# --- resources ---------------------------------------------------------------------------------
class TestResources:
    def test_loader_says_what_it_needs_and_has_before_allocating(
        self, honest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        monkeypatch.setattr("datasets.preflight.available_bytes", lambda: 100_000)
        before = hashes(honest)
        code, out, err = cli("export", "minari", str(honest), "--dataset-id", "dqfd/bomb-v0",
                             "--root", str(tmp_path))  # fmt: skip
        one_error(code, out, err, r"episode_0: reading it needs [\d.]+ kB of memory, and 100 kB "
                  "is available")  # fmt: skip
        assert hashes(honest) == before and listing(tmp_path) == []
        import tracemalloc

        from datasets.reader import DemoFile, DemoFileError

        with DemoFile(honest) as demos:
            tracemalloc.start()
            with pytest.raises(DemoFileError, match="needs .* of memory, and 100 kB"):
                demos.load(0)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        assert peak < 100_000  # refused before the episode's 0.57 MB were taken

    def test_training_says_what_the_whole_file_needs_before_loading_any_episode(
        self, honest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        from datasets.reader import DemoFile

        with DemoFile(honest) as demos:
            one = demos.load_bytes(0)
            total = sum(demos.load_bytes(i) for i in range(len(demos)))
            held = sum(a.nbytes for a in vars(demos.load(0)).values() if isinstance(a, np.ndarray))
            assert held <= one <= held + 8 * 40  # what it reads: the episode and its extra labels
        # memory for each episode alone, not for all of them: refused before the first load
        monkeypatch.setattr("datasets.preflight.available_bytes", lambda: total - 1)
        loads: list[int] = []
        monkeypatch.setattr(DemoFile, "load", lambda self, i, rgb=False: loads.append(i))
        before = hashes(honest)
        code, out, err = cli("train", "--demos", str(honest), "--out", str(tmp_path / "run"),
                             "--quiet", "--no-verdict")  # fmt: skip
        one_error(code, out, err, r"loading its \d+ episodes needs [\d.]+ [kM]B of memory, and "
                  r"[\d.]+ [kM]B is available")  # fmt: skip
        assert loads == [] and hashes(honest) == before and not (tmp_path / "run").exists()

    def test_available_memory_counts_an_address_space_limit(self) -> None:
        code = (
            "import resource; resource.setrlimit(resource.RLIMIT_AS, (2**31, 2**31)); "
            "from datasets.preflight import available_bytes; print(available_bytes())"
        )
        have = int(subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                                  text=True, timeout=60, check=True).stdout)  # fmt: skip
        assert 0 < have < 2**31


# --- options -----------------------------------------------------------------------------------
NUMERIC_OPTIONS = [
    (["eval", "RUN", "--seed", "-1"], "--seed"),
    (["eval", "RUN", "--seed", "4294967296"], "--seed"),
    (["eval", "RUN", "--episodes", "0"], "--episodes"),
    (["eval", "RUN", "--eps", "nan"], "--eps"),
    (["eval", "RUN", "--max-steps", "0"], "--max-steps"),
    (["watch", "RUN", "--seed", "-1"], "--seed"),
    (["watch", "RUN", "--episodes", "0"], "--episodes"),
    (["watch", "RUN", "--eps", "2"], "--eps"),
    (["watch", "RUN", "--speed", "inf"], "--speed"),
    (["watch", "RUN", "--zoom", "0"], "--zoom"),
    (["inspect", "F", "--episode", "-1", "--video", "v.gif"], "--episode"),
    (["inspect", "F", "--fps", "0"], "--fps"),
    (["record", "--episodes", "0"], "--episodes"),
    (["record", "--seed", "-1"], "--seed"),
    (["record", "--play-minutes", "nan"], "--play-minutes"),
    (["record", "--max-minutes", "inf"], "--max-minutes"),
    (["record", "--speed", "0"], "--speed"),
    (["record", "--zoom", "0"], "--zoom"),
    (["train", "--threads", "0"], "--threads"),
    (["train", "--gamma", "nan"], "--gamma"),
    (["train", "--batch-size", "x"], "--batch-size"),
]


class TestOptions:
    @pytest.mark.parametrize("args,option", NUMERIC_OPTIONS, ids=[" ".join(a) for a, _ in
                             NUMERIC_OPTIONS])  # fmt: skip
    def test_a_bad_value_names_its_option(self, args: list[str], option: str) -> None:
        code, out, err = cli(*args)
        assert code == 2 and "Traceback" not in err
        line = err.strip().splitlines()[-1]
        assert line.startswith("Error: Invalid value for") and f"'{option}'" in line, err

    def test_episode_not_in_the_file_names_the_option(self, honest: Path, tmp_path: Path) -> None:
        one_error(*cli("inspect", str(honest), "--video", str(tmp_path / "v.gif"), "--episode",
                       "9"), rf"--episode 9: {honest}: no episode 9 \(ids 0..1\)")  # fmt: skip
