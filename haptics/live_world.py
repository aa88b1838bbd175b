"""The world ahead: a process of its own steps the world in compiled blocks on the readings the device loop sends.

The device loop (:mod:`haptics.live`) and the world's process share three
small arrays, files in a folder of ``/dev/shm`` mapped by both
(``numpy.memmap``, shared pages, no copy):

* ``readings`` ``(n, n_dof)``: the reading each tick used, written by the loop
  right after it computed the tick's force;
* ``anchors`` ``(n, n_dof)``: what the world published per sample (for the
  teleoperation: the coupling's anchor, :mod:`haptics.live_coupling`);
* ``counts`` ``(4,)`` int64: readings written, samples the world has published, the first reading given
  (1), the world's initial state ready (1).

Each side writes its values, then the count (on x86 stores are seen in the
order they are made, and the other side reads the count first). The loop
wakes the world through a pipe, one byte every ``block`` readings, and when
it closes the pipe the world finishes the samples left and writes its
record. The world's process is started and its programs compiled before the
loop starts (:class:`WorldAhead`); inside it, :class:`WorldFeed` is its end of
the arrays.
"""

from __future__ import annotations

import os
import pickle
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["WORLD_PRIORITY", "WorldAhead", "WorldError", "WorldFeed"]

#: the world's real-time priority: below the loop's (10) and the simulated device's (5), so that on two busy
#: cores the loop's tick and the device's sample preempt a block of the world, never the reverse
WORLD_PRIORITY = 2


class WorldError(RuntimeError):
    """The world's process failed (it did not start, or it died); the message gives its last words."""


def _arrays(folder: Path, n: int, n_dof: int, dtype, mode: str):
    counts = np.memmap(folder / "counts", np.int64, mode, shape=(4,))
    readings = np.memmap(folder / "readings", dtype, mode, shape=(max(n, 1), n_dof))
    anchors = np.memmap(folder / "anchors", dtype, mode, shape=(max(n, 1), n_dof))
    if mode == "w+":  # every page touched now, not at its first tick (a page fault under memory pressure: ms)
        for array in (counts, readings, anchors):
            array[...] = 0
    return counts, readings, anchors


class WorldAhead:
    """The device loop's end: starts ``python -m MODULE CONFIG`` and shares the arrays with it.

    Args:
      module: the world's entry point; its ``main`` builds the world, attaches a :class:`WorldFeed`, compiles,
        prints ``READY`` and serves.
      config: the world's description (pickled for it); ``folder``, ``n``, ``n_dof``, ``dtype``, ``block``
        and ``pipe`` are added.
      n: samples; n_dof: values per reading; dtype: of readings and anchors; block: samples per compiled call.
      env: the process's environment (``None``: this one's).

    Start it early (it builds and compiles for seconds), do other work, then :meth:`wait_ready`.
    """

    def __init__(self, module: str, config: dict, *, n: int, n_dof: int, dtype, block: int, env=None):
        shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
        self.folder = tempfile.TemporaryDirectory(prefix="physplan-world-", dir=shm)
        folder = Path(self.folder.name)
        self.block = int(block)
        self.counts, self.readings, self.anchors = _arrays(folder, n, n_dof, np.dtype(dtype), "w+")
        read_end, self.pipe = os.pipe()
        config = dict(config, folder=str(folder), n=n, n_dof=n_dof, dtype=np.dtype(dtype).str, block=self.block)
        config["pipe"] = read_end
        with open(folder / "config.pkl", "wb") as f:
            pickle.dump(config, f)
        self.record_path = folder / "record.npz"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, str(folder / "config.pkl")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            pass_fds=(read_end,),
            env=env,
        )
        os.close(read_end)

    def wait_ready(self, startup_timeout=120.0) -> None:
        """Wait for the world to be built and compiled.

        Raises:
          WorldError: it did not start within ``startup_timeout`` seconds.
        """
        end = time.perf_counter() + startup_timeout
        while True:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(end - time.perf_counter(), 0.0))
            line = self.proc.stdout.readline() if ready else ""
            if line.startswith("READY"):
                break
            if not line or time.perf_counter() > end:
                self.stop()
                raise WorldError(f"the world's process did not start: {self.last_words()}")

    def last_words(self) -> str:
        if self.proc.poll() is None:
            return "no answer"
        return (self.proc.stderr.read() or f"exit status {self.proc.returncode}").strip()[-800:]

    def begin(self, first, timeout=60.0) -> None:
        """Give the world the device's first reading (tick 0's) and wait until it has its initial state.

        Raises:
          WorldError: it died or did not answer within ``timeout`` seconds.
        """
        self.readings[0] = first
        self.counts[2] = 1
        os.write(self.pipe, b"\0")
        end = time.perf_counter() + timeout
        while self.counts[3] == 0:
            if not self.alive() or time.perf_counter() > end:
                raise WorldError(f"the world's process did not take the first reading: {self.last_words()}")
            time.sleep(1e-3)

    def published(self) -> int:
        """Samples the world has published."""
        return int(self.counts[1])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, k: int, reading) -> None:
        """Hand the world tick ``k``'s reading (wakes it every ``block`` readings)."""
        self.readings[k] = reading
        self.counts[0] = k + 1
        if (k + 1) % self.block == 0:
            os.write(self.pipe, b"\0")

    def finish(self, timeout=60.0) -> dict:
        """Close the pipe (the world runs the samples left and writes its record); its record as arrays.

        Raises:
          WorldError: the world died, or wrote no record.
        """
        if self.pipe is not None:
            os.close(self.pipe)
            self.pipe = None
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
        if self.proc.returncode != 0 or not self.record_path.is_file():
            raise WorldError(f"the world's process failed: {self.last_words()}")
        with np.load(self.record_path) as data:
            return {k: np.asarray(data[k]) for k in data.files}

    def stop(self) -> None:
        if self.pipe is not None:
            os.close(self.pipe)
            self.pipe = None
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()
        self.folder.cleanup()


class WorldFeed:
    """The world's end of the arrays (in the world's process), from the config :class:`WorldAhead` wrote."""

    def __init__(self, config: dict):
        self.folder = Path(config["folder"])
        self.n, self.block = int(config["n"]), int(config["block"])
        self.pipe = int(config["pipe"])
        self.counts, self.readings, self.anchors = _arrays(
            self.folder, self.n, int(config["n_dof"]), np.dtype(config["dtype"]), "r+"
        )
        self.closed = False

    def first(self):
        """Block until the loop gave the first reading (:meth:`WorldAhead.begin`); it (``None``: the loop closed)."""
        while not self.closed and self.counts[2] == 0:
            if not os.read(self.pipe, 4096):
                self.closed = True
        return np.array(self.readings[0]) if self.counts[2] else None

    def started(self) -> None:
        """Tell the loop the world has its initial state."""
        self.counts[3] = 1

    def wait(self, want: int) -> int:
        """Block until ``want`` readings are in or the loop closed the pipe; the readings in."""
        while not self.closed and int(self.counts[0]) < want:
            if not os.read(self.pipe, 4096):
                self.closed = True
        return int(self.counts[0])

    def publish(self, start: int, values) -> None:
        """Publish the samples ``start ..`` (their anchors)."""
        values = np.asarray(values)
        self.anchors[start : start + len(values)] = values
        self.counts[1] = start + len(values)

    def write(self, arrays: dict) -> None:
        """The world's record, ``record.npz`` in the shared folder (atomically)."""
        import io

        from mass_net.files import write_atomic

        buf = io.BytesIO()
        np.savez(buf, **arrays)
        write_atomic(self.folder / "record.npz", buf.getvalue())
