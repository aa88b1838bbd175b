"""One memory budget for everything large that a world allocates, checked before allocating.

A generated or loaded terrain (its heightfield grids and triangle net, its
balls), the contact grid's tables, a chunk of plans and its recorded frames:
each is estimated from the sizes it is asked for, and refused with a
:class:`OverBudget` error (a ``ValueError``) naming what it was for, the
estimate and the budget when the estimate does not fit, instead of being
killed by the kernel minutes later with no message.

A :class:`Budget` is a value: the limit (bytes), where it came from, the
option that changes it, and what is already held under it by the earlier
stages of a build (:meth:`Budget.holding`). Every builder that allocates by
the size of its input takes ``memory_budget=``: a :class:`Budget`, a number
of bytes, or ``None`` for :func:`default_budget` (half this machine's
memory)::

    from mass_net import memory, terrain

    budget = memory.Budget(memory.parse_size("2G"), source="2 GiB for the terrain")
    ground = terrain.hills((50.0, 50.0), 0.4, memory_budget=budget)

An estimate is the peak of the host arrays of one stage (what it keeps and its
temporaries), measured with ``tracemalloc`` and written next to each
estimator with its figures; a test keeps it within a factor of 2 of the
measured peak.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re

__all__ = ["Budget", "OverBudget", "as_budget", "default_budget", "format_bytes", "parse_size", "physical_memory"]

_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40, "P": 2**50}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([kmgtp]?)(?:i?b)?\s*$", re.IGNORECASE)
_FALLBACK_MEMORY = 8 * 2**30  # bytes, where the machine does not say


def format_bytes(n) -> str:
    """``n`` bytes for people, about 3 significant digits: ``"512 B"``, ``"1.50 KiB"``, ``"31.3 GiB"``."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            break
        n /= 1024
    if unit == "B":
        return f"{n:.0f} B"
    digits = 0 if abs(n) >= 100 else 1 if abs(n) >= 10 else 2
    return f"{n:.{digits}f} {unit}"


def parse_size(text) -> int:
    """Bytes from a size: ``"8G"``, ``"512M"``, ``"1.5g"``, ``"64KiB"``, ``"4096"``.

    The suffixes ``K``, ``M``, ``G``, ``T``, ``P`` are powers of 1024 (an
    optional ``B`` or ``iB`` after them is accepted), case-insensitive; no
    suffix is bytes. Raises ``ValueError`` for anything else, zero included.
    """
    match = _SIZE.match(str(text))
    if not match:
        raise ValueError(
            f"expected a size in bytes, optionally with a suffix K, M, G or T (powers of 1024) such as 8G or 512M, "
            f"got {str(text)!r}"
        )
    value = float(match.group(1)) * _UNITS[match.group(2).upper()]
    if not (value >= 1 and math.isfinite(value)):
        raise ValueError(f"a memory size must be at least 1 byte, got {str(text)!r}")
    return int(value)


def physical_memory() -> int:
    """Bytes of memory this process may use: the machine's physical memory, or its cgroup's limit if lower."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = _FALLBACK_MEMORY
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                limit = f.read().strip()
        except OSError:
            continue
        if limit.isdigit() and 0 < int(limit) < total:
            total = int(limit)
    return int(total)


class OverBudget(ValueError):
    """An allocation refused before it was made: its estimate does not fit in the budget.

    Attributes:
      what: what the memory was for (``"the hills heightfield of 1,000,001 x 1,000,001 samples"``).
      estimate: bytes it would need.
      budget: the :class:`Budget` it was checked against (``budget.held``: bytes already held).
      advice: what to change (``"use a smaller size or a larger spacing"``), or ``""``.
    """

    def __init__(self, what, estimate, budget, advice=""):
        self.what = str(what)
        self.estimate = int(estimate)
        self.budget = budget
        self.advice = str(advice)
        super().__init__(self.describe())

    def describe(self, advice=None) -> str:
        """The message, with ``advice`` (default: the error's own) in place of what to change."""
        advice = self.advice if advice is None else advice
        b = self.budget
        held = f" on top of the {format_bytes(b.held)} already held" if b.held else ""
        fix = f"{advice}, or raise {b.option}" if advice else f"raise {b.option}"
        return (
            f"{self.what} would need about {format_bytes(self.estimate)}{held}, over the memory budget of "
            f"{format_bytes(b.limit)} ({b.source}); {fix}"
        )


@dataclasses.dataclass(frozen=True)
class Budget:
    """A memory budget (bytes) that large host allocations are checked against before they are made.

    Attributes:
      limit: bytes, positive.
      source: where the limit came from, quoted in refusals (``"half this machine's 23.4 GiB"``).
      option: what raises it, quoted in refusals (``"memory_budget"``; the CLI: ``"--max-memory"``).
      held: bytes already held under this budget by earlier stages of a build.
    """

    limit: int
    source: str = "memory_budget"
    option: str = "memory_budget"
    held: int = 0

    def __post_init__(self):
        if not (isinstance(self.limit, int) and self.limit > 0):
            raise ValueError(f"a memory budget must be a positive number of bytes, got {self.limit!r}")

    @property
    def left(self) -> int:
        """Bytes not yet held (may be negative)."""
        return self.limit - self.held

    def fits(self, estimate) -> bool:
        return self.held + estimate <= self.limit

    def require(self, estimate, what, advice="") -> None:
        """Raise :class:`OverBudget` when ``estimate`` bytes on top of :attr:`held` exceed :attr:`limit`."""
        if not self.fits(estimate):
            raise OverBudget(what, estimate, self, advice)

    def holding(self, nbytes) -> Budget:
        """This budget with ``nbytes`` more held (what a finished stage keeps)."""
        return dataclasses.replace(self, held=self.held + int(nbytes))


def default_budget(*, option="memory_budget") -> Budget:
    """Half of :func:`physical_memory`: room for the rest of the machine and for the compiled programs."""
    total = physical_memory()
    return Budget(total // 2, source=f"half this machine's {format_bytes(total)}", option=option)


def as_budget(value) -> Budget:
    """A :class:`Budget` from a ``memory_budget=`` argument: a Budget, a number of bytes, or ``None`` (the default)."""
    if value is None:
        return default_budget()
    if isinstance(value, Budget):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 1:
        raise ValueError(f"memory_budget must be a Budget or a positive number of bytes, got {value!r}")
    return Budget(int(value), source=f"memory_budget = {int(value):,} bytes")
