"""How the live run's three processes keep time: the knobs beside ``SCHED_FIFO``, each measured on its own.

The loop (:mod:`haptics.live`), the world ahead (:mod:`haptics.live_world`)
and the simulated device (:mod:`haptics.live_sim`) run under ``SCHED_FIFO``
(:func:`haptics.live.realtime`); yet on the 2-core virtual machine the loop's
wake-ups still came more than half a period late at times, the larger part
of its deadline misses on a quiet machine. :class:`Timing` holds what else a
real-time process can do about it, so that each can be switched on alone and
measured (``benchmarks/bench_haptics.py --only live --variants ...``):

* ``spin``: the loop spins (busy-waits) the last ``spin`` seconds before each
  tick instead of sleeping in ``select`` (a wake-up that comes late by less
  than that costs nothing);
* ``timer_slack_ns``: ``prctl(PR_SET_TIMERSLACK)`` of every process (Linux
  lets a sleeping thread's timer fire up to 50 us late by default to group
  wake-ups; real-time threads already get none, so this matters where
  ``SCHED_FIFO`` is refused);
* ``pin``: CPU affinity, the loop's process on one CPU and the world's and
  the device's on the others, so that a block of the world or a sample of
  the device never has to be moved off the loop's CPU when its tick comes;
* ``xla_threads``: the world's and the device's XLA on one thread
  (``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
  intra_op_parallelism_threads=1``): their programs are small, and a pool of
  workers woken for each is that many more real-time threads to schedule
  (the flags keep Eigen's work on the calling thread; they do not shrink the
  process's pools: 17 threads with and without, jaxlib 0.10);
* ``mlock``: ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`` in every
  process: no page of theirs is paged out under memory pressure (a fault to
  bring one back costs milliseconds), without locking the libraries' pages
  that are never touched.

``Timing.parse("spin=1e-4,slack=1,pin,xla1,mlock")`` is the text form the
command line takes (``--timing``).

Measured (``bench_haptics.py --only live --variants ... --rounds R``, 10 s
runs at 1 kHz with ``sim://`` run one sample ahead, 2-core Xeon VM shared
with other work at load 6.5 to 9, 2026-12-22, variants alternated in the
same period; deadline misses, median of the runs and their range):

==================================  ====  ===================  ====================
variant                             runs  misses               of them not stolen
==================================  ====  ===================  ====================
default (spin 0.3 ms)               11    0.03 % (0.00-2.07)   0.02 % (0.00-0.31)
spin=0 (sleep only)                 3     0.10 % (0.01-0.17)   0.10 % (0.01-0.15)
spin=1e-4                           3     0.07 % (0.05-0.15)   0.04 % (0.00-0.10)
spin=6e-4                           7     0.06 % (0.00-0.32)   0.05 % (0.00-0.08)
slack=1                             3     0.15 % (0.02-1.63)   0.15 % (0.02-0.20)
pin                                 7     0.05 % (0.00-1.48)   0.03 % (0.00-0.79)
xla1                                7     0.19 % (0.00-9.13)   0.03 % (0.00-0.19)
mlock                               11    0.04 % (0.00-0.84)   0.03 % (0.00-0.58)
pin,mlock,slack=1                   4     0.035 % (0.01-0.48)  0.035 % (0.01-0.30)
pin,xla1,mlock,slack=1              7     0.01 % (0.00-4.60)   0.01 % (0.00-0.08)
pin,xla1,mlock,slack=1,spin=6e-4    4     0.015 % (0.00-0.05)  0.015 % (0.00-0.04)
==================================  ====  ===================  ====================

The spread within a variant (one run in ten meets a freeze of the machine
of hundreds of ms of steal) is larger than any difference between them, so
none is on by default: spinning matters for the jitter (p99 3 us with a
spin, 46 to 50 us without), the rest is not told apart from the default on
this machine. Runs with ``xla1`` met large steal (130 to 1,380 ms in 10 s)
in 4 of 18 against 3 of 49 without, unexplained; pinned, the loop missed by
its own step 36 times in one run (its one CPU taken, it could not move).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os

__all__ = ["Timing", "TimingError"]

_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
_XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class TimingError(ValueError):
    """A ``--timing`` text that cannot be read; the message says which part."""


@dataclasses.dataclass(frozen=True)
class Timing:
    """The timing knobs of a live run (see the module docstring); the defaults are the loop's as measured.

    Attributes:
      spin: seconds the loop spins before each tick (0 .. one period).
      timer_slack_ns: ``PR_SET_TIMERSLACK`` of every process (ns, >= 1; ``None``: the system's).
      pin: the loop on the first CPU, the world and the device on the others (where there are two or more).
      xla_threads: the world's and the device's XLA on one thread.
      mlock: ``mlockall`` in every process.
    """

    spin: float = 3e-4
    timer_slack_ns: int | None = None
    pin: bool = False
    xla_threads: bool = False
    mlock: bool = False

    @classmethod
    def parse(cls, text: str) -> Timing:
        """``"spin=S,slack=NS,pin,xla1,mlock"`` (any of them, any order; ``""``: the defaults).

        Raises:
          TimingError: an unknown knob, or a value out of range.
        """
        values = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            key, _, value = part.partition("=")
            try:
                if key == "spin":
                    values["spin"] = float(value)
                    if not 0.0 <= values["spin"] <= 1.0:
                        raise ValueError
                elif key == "slack":
                    values["timer_slack_ns"] = int(value)
                    if values["timer_slack_ns"] < 1:
                        raise ValueError
                elif key in ("pin", "xla1", "mlock") and not value:
                    values[{"xla1": "xla_threads"}.get(key, key)] = True
                else:
                    raise TimingError(f"--timing: unknown knob {part!r} (known: spin=S, slack=NS, pin, xla1, mlock)")
            except ValueError as err:
                if isinstance(err, TimingError):
                    raise
                raise TimingError(f"--timing: {part!r}: spin is 0..1 s, slack an integer >= 1 ns") from None
        return cls(**values)

    def helper_env(self, env: dict) -> dict:
        """The environment of the world's and the device's processes (``env`` with their XLA flags)."""
        if not self.xla_threads:
            return env
        return dict(env, XLA_FLAGS=(env.get("XLA_FLAGS", "") + " " + _XLA_ONE_THREAD).strip())

    def cpus(self, loop: bool) -> set[int] | None:
        """The CPUs of the loop's process (``loop``) or of a helper's; ``None``: not pinned."""
        if not self.pin:
            return None
        try:
            mine = sorted(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            return None
        if len(mine) < 2:
            return None
        return {mine[0]} if loop else set(mine[1:])

    def apply(self, *, loop: bool) -> dict:
        """Apply the knobs to this process, every thread of it (``loop``: the loop's, else a helper's).

        Returns what was granted: ``{"cpus", "timer_slack_ns", "mlock"}`` (``None`` / ``False`` where not).
        """
        libc = ctypes.CDLL(None, use_errno=True)
        granted = {"cpus": None, "timer_slack_ns": None, "mlock": False}
        cpus = self.cpus(loop)
        for name in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                if cpus is not None:
                    os.sched_setaffinity(int(name), cpus)
                    granted["cpus"] = sorted(cpus)
        if self.timer_slack_ns is not None and libc.prctl(_PR_SET_TIMERSLACK, int(self.timer_slack_ns), 0, 0, 0) == 0:
            granted["timer_slack_ns"] = int(self.timer_slack_ns)  # this thread's, inherited by those it starts
        if self.mlock:
            granted["mlock"] = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0
        return granted
