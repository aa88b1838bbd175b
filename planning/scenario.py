"""Scenario files: a plan, its vehicle and its world, in TOML (schema version 1).

A scenario file says what to simulate: the vehicle and where it starts, the
terrain it drives on (3-D), the safe channel and obstacles of the geometric
plan, its subgoals and how the physical targets pull, and how placements are
tuned. :func:`load` reads one into frozen dataclasses (:class:`Scenario`),
checking everything first: every problem in the file is reported at once, each
naming its key path (``channel.half_width``, ``obstacles[2].radius``,
``subgoals[0].position``), what was expected and what was found, in one
:class:`ScenarioError`. :func:`dump` writes a scenario back (atomically),
optionally with tuned target placements.

Example::

    schema = 1
    name = "corridor-train"
    dim = 2                              # 2: planar world; 3: vehicle on a terrain under gravity

    [sim]
    dt = 0.001                           # s
    duration = 30.0                      # s

    [vehicle]
    kind = "train"                       # train | rover6 | rigid6 | tracked
    start = [0.0, 0.0]                   # m, (x, y)
    n_carts = 3                          # a TrainSpec parameter

    [channel]
    centerline = [[0.0, 0.0], [10.0, 0.0], [14.0, 4.0]]
    half_width = 1.2

    [[obstacles]]
    center = [5.0, 0.3]
    radius = 0.5

    [[subgoals]]
    position = [10.0, 0.0]
    tolerance = 0.6

    [targets]
    placements = [[10.0, 0.5]]           # optional: one (x, y) per subgoal

Conventions: lengths in m, times in s, angles of ``heading`` in rad, forces in
N, stiffnesses in N/m, dampings in N*s/m. TOML integers are accepted where a
number is expected (``1`` for ``1.0``), never the other way round (``2.0`` is
not a count), and booleans are never numbers. Numbers must be finite (TOML
``nan`` and ``inf`` are refused). "Positive" means > 0; "non-negative" >= 0. A
point ``[x, y]`` is an array of exactly 2 numbers. Relative file paths resolve
against the folder of the scenario file. Unknown keys anywhere are problems,
reported with the nearest valid name.

Top level (required unless a default is given):

* ``schema``: the format version, must be ``1``.
* ``name``: a non-empty string.
* ``dim``: ``2`` (a planar world: the ``train``) or ``3`` (a vehicle on a
  terrain under gravity: ``rover6``, ``rigid6`` or ``tracked``).

``[sim]`` (optional):

* ``dt = 0.001``: time step (s), positive, less than ``duration``.
* ``duration = 30.0``: simulated time (s), positive; ``round(duration / dt)``
  steps, at most 10,000,000.
* ``sample_every``: the physical targets switch and the metrics are sampled
  every this many steps (positive integer); default about every 0.01 s,
  ``max(1, round(0.01 / dt))``.
* ``settle = 1.0``: 3-D only: time (s) the vehicle settles onto the terrain
  before the plan starts, non-negative; ``round(settle / dt)`` steps, at most
  10,000,000.
* ``drag = 0.0``: medium drag coefficient ``c`` (N*s/m): a force ``-c v`` on every mass, non-negative.
* ``precision = "float32"``: ``"float32"`` or ``"float64"``.

``[vehicle]`` (required):

* ``kind``: ``"train"`` (dim 2), ``"rover6"``, ``"rigid6"`` or ``"tracked"`` (dim 3).
* ``start``: ``[x, y]`` (m) of the vehicle's reference point; it must lie
  within ``channel.half_width`` of the channel centerline, and the world
  builder then checks every part of the vehicle (:func:`planning.world.check_start`).
* ``heading = 0.0``: rad, about z, from the x axis.
* ``tip_over_deg = 45.0``: tilt (degrees) counted as tipping over, in (0, 180].
* any other key is a parameter of the kind's spec dataclass in
  :mod:`mass_net.vehicles` (``TrainSpec`` for train, ``Rover6Spec`` for rover6
  and rigid6 (except ``locked``: rigid6 is rover6 locked), ``TrackedSpec`` for
  tracked), e.g. ``n_carts = 3``. The spec's default gives the type: a float
  field takes any number, an integer field an integer (from 1 to 1,000: they
  are counts), a boolean field ``true`` or ``false``; numbers must be
  non-negative (they are lengths, masses, gains and coefficients), and the
  masses (``*_mass``) and ``slip_velocity`` positive. Omitted ones keep the
  spec's defaults. A vehicle the builder cannot make of the values (a
  tracked wheel's groove wider than its track balls can span) is refused
  when its world is built, under the key ``vehicle``.

``[terrain]`` (required when ``dim = 3``, refused when ``dim = 2``):

* ``source``: ``"plane"``, ``"heightfield"``, ``"mesh"``, ``"hills"`` or ``"rocks"``.
* ``file``: the terrain file, required for ``mesh`` and ``heightfield`` and
  then it must exist (ignored by the other sources). A heightfield is a
  ``.npz`` with arrays ``z`` (heights, m, ``z[row, col]``) and ``spacing``
  (m), or a bare ``.npy`` height array (then ``spacing`` is required). A mesh
  is any format trimesh reads (``.obj``, ``.stl``, ``.ply``, ``.off``,
  ``.glb``, ``.gltf``, ...).
* ``size = [20.0, 12.0]``: ``[x, y]`` extent (m) of a generated patch (plane,
  hills, rocks), two positive numbers.
* ``height = 0.4``: relief (m, non-negative): peak to trough of hills; of
  the hilly ground under rocks (``0``: flat ground); the level of a plane.
* ``seed = 1``: seed of the hills and rocks generators (and of the dynamic
  meshing's jitter), a non-negative integer.
* ``n_bumps``: number of hills' bumps, a positive integer (default: one per
  10 m^2).
* ``n_rocks = 10``: number of rocks, an integer >= 0.
* ``rock_radius = [0.1, 0.3]``: ``[min, max]`` rock radius (m), positive, min <= max.
* ``origin``: ``[x0, y0]`` (m) of the lower-left corner of a generated patch;
  default: the world builder centres the patch on the channel.
* ``spacing``: grid spacing (m), positive: of a generated patch (default: the
  generator's), or of a ``.npy`` heightfield (required), overriding a ``.npz``'s.
* ``ball_radius``: terrain ball radius (m), positive (default: chosen from the
  wheels, :func:`mass_net.terrain.choose_ball_radius`).
* ``meshing``: ``"direct"`` (balls placed under the surface) or
  ``"dynamic"`` (the paper's dynamic ball meshing); default ``"dynamic"`` for
  a mesh, which requires it, ``"direct"`` otherwise.
* ``stiffness = 1.0e5`` (N/m, positive), ``damping = 600.0`` (N*s/m),
  ``friction = 0.8`` (-), ``rolling_resistance = 0.02`` (-), all
  non-negative, and ``slip_velocity = 0.01`` (m/s, positive): the ground's
  contact law with the wheels.

``[channel]`` (required): the safe channel of the geometric plan.

* ``centerline``: ``[[x, y], ...]`` (m), at least 2 points, consecutive points distinct.
* ``half_width``: half the channel's width (m), positive.
* ``safety_distance = 0.2``: margin (m) added to the borders' interaction
  area (the generalized obstacles), non-negative.
* ``ball_radius``: radius (m) of the border balls, positive (default: the world builder's).
* ``stiffness = 2.0e4`` (N/m, positive), ``damping = 200.0`` (N*s/m, non-negative): of the borders.

``[[obstacles]]`` (optional, any number): rocks of the plan.

* ``center``: ``[x, y]`` (m).
* ``radius``: m, positive.
* ``height``: 3-D rock height (m), positive (default: ``radius``).

``[[subgoals]]`` (at least one), in the order the vehicle reaches them:

* ``position``: ``[x, y]`` (m), within ``channel.half_width`` of the centerline.
* ``tolerance = 0.5``: reached within this distance (m), positive.

``[targets]`` (optional): the physical targets that pull the vehicle.

* ``stiffness = 40.0`` (N/m, positive), ``max_force = 120.0`` (N, positive),
  ``damping = 20.0`` (N*s/m, non-negative): the saturated attraction.
* ``placements``: ``[[x, y], ...]`` (m), one per subgoal: where each target is
  placed (default: the subgoal positions). Tuning writes these.
* ``switching_width = 0.1``: sharpness (m) of the soft, differentiable
  switching from one target to the next, positive.

``[tune]`` (optional): how placements are tuned.

* ``method = "adam"``: ``"adam"``, ``"cem"``, ``"random"`` or ``"hybrid"``.
* ``starts = 8``, ``iters = 20``: positive integers (sized for a first success in about a minute on 2 cores);
  ``seed = 0``: a non-negative integer.
* ``learning_rate = 0.05``: positive; ``spread = 1.0`` (m) and ``clip = 1.0``: non-negative.
* ``w_progress = 1.0``, ``w_channel = 10.0``, ``w_obstacle = 10.0``,
  ``w_tilt = 0.1``, ``w_time = 0.1``, ``w_effort = 0.0``: non-negative
  weights of the cost terms.

``[uncertainty]`` (optional): distributions of what is only roughly known
(ground friction, rolling resistance and stiffness, the vehicle's mass, its
start pose, the targets' stiffness, a random relief), for evaluation and
tuning over sampled worlds (``physplan evaluate --ensemble N``); every key
is documented in :mod:`planning.uncertainty`.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import tomli_w

from mass_net.files import write_atomic
from planning import uncertainty as uncertainty_lib

__all__ = [
    "SCHEMA_VERSION",
    "Channel",
    "Obstacle",
    "Problem",
    "Scenario",
    "ScenarioError",
    "Sim",
    "Subgoal",
    "Targets",
    "Terrain",
    "Tune",
    "Vehicle",
    "dump",
    "from_dict",
    "load",
    "loads",
    "to_dict",
    "with_placements",
]

SCHEMA_VERSION = 1
MAX_STEPS = 10_000_000
MAX_VEHICLE_COUNT = 1_000  # carts, track balls: a vehicle of thousands of parts is a typo, and slow to build

KINDS_2D = ("train",)
KINDS_3D = ("rover6", "rigid6", "tracked")
SOURCES = ("plane", "heightfield", "mesh", "hills", "rocks")
MESHINGS = ("direct", "dynamic")
METHODS = ("adam", "cem", "random", "hybrid")
PRECISIONS = ("float32", "float64")
# Mesh suffixes trimesh reads without extras; others are asked of trimesh itself.
_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")


# -- errors -------------------------------------------------------------------


class Problem(NamedTuple):
    """One problem of a scenario: the key path (``""`` for the file as a whole) and what is wrong."""

    key: str
    message: str


class ScenarioError(ValueError):
    """A scenario that cannot be used, with every problem found in it.

    Attributes:
      file: the scenario file (``None`` for text or a dict without one).
      problems: the :class:`Problem` s, in file order.
    """

    def __init__(self, file, problems):
        self.file = None if file is None else str(file)
        self.problems = list(problems)
        super().__init__(self._render())

    def _render(self):
        n = len(self.problems)
        head = f"{self.file or '<scenario>'}: {n} problem{'' if n == 1 else 's'}:"
        lines = [f"  - {p.key}: {p.message}" if p.key else f"  - {p.message}" for p in self.problems]
        return "\n".join([head, *lines])

    def __str__(self):
        return self._render()


# -- the dataclasses ----------------------------------------------------------


class _Params(Mapping):
    """A read-only, hashable mapping (vehicle kind parameters)."""

    __slots__ = ("_items",)

    def __init__(self, items=()):
        self._items = dict(items)

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self):
        return iter(self._items)

    def __len__(self):
        return len(self._items)

    def __hash__(self):
        return hash(tuple(sorted(self._items.items())))

    def __repr__(self):
        return f"{{{', '.join(f'{k!r}: {v!r}' for k, v in self._items.items())}}}"


@dataclasses.dataclass(frozen=True)
class Sim:
    """Time integration. ``dt``, ``duration``, ``settle`` in s; ``drag`` in N*s/m (per mass)."""

    dt: float = 0.001
    duration: float = 30.0
    sample_every: int | None = None
    settle: float = 1.0
    drag: float = 0.0
    precision: str = "float32"

    @property
    def steps(self) -> int:
        """Number of integration steps, ``round(duration / dt)``."""
        return round(self.duration / self.dt)

    @property
    def sample_steps(self) -> int:
        """Steps between recorded trajectory samples (``sample_every``, default about 0.01 s)."""
        return self.sample_every or max(1, round(0.01 / self.dt))


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """The vehicle: ``kind``, ``start`` ``(x, y)`` (m), ``heading`` (rad), ``tip_over_deg`` (degrees).

    ``params`` holds the kind-specific spec parameters given in the file
    (fields of ``TrainSpec``, ``Rover6Spec`` or ``TrackedSpec``), a read-only
    mapping; pass ``dict(params)`` to :func:`mass_net.vehicles.build` as the spec.
    """

    kind: str
    start: tuple[float, float]
    heading: float = 0.0
    tip_over_deg: float = 45.0
    params: Mapping[str, Any] = dataclasses.field(default_factory=_Params)

    def __post_init__(self):
        if not isinstance(self.params, _Params):
            object.__setattr__(self, "params", _Params(self.params))


@dataclasses.dataclass(frozen=True)
class Terrain:
    """The terrain of a 3-D scenario; see the module docstring for each field. ``file`` is absolute."""

    source: str
    file: Path | None = None
    size: tuple[float, float] = (20.0, 12.0)
    height: float = 0.4
    seed: int = 1
    n_bumps: int | None = None
    n_rocks: int = 10
    rock_radius: tuple[float, float] = (0.1, 0.3)
    origin: tuple[float, float] | None = None
    spacing: float | None = None
    ball_radius: float | None = None
    meshing: str = "direct"
    stiffness: float = 1.0e5
    damping: float = 600.0
    friction: float = 0.8
    rolling_resistance: float = 0.02
    slip_velocity: float = 0.01


@dataclasses.dataclass(frozen=True)
class Channel:
    """The safe channel: ``centerline`` ``((x, y), ...)`` (m) and ``half_width`` (m), its borders' law."""

    centerline: tuple[tuple[float, float], ...]
    half_width: float
    safety_distance: float = 0.2
    ball_radius: float | None = None
    stiffness: float = 2.0e4
    damping: float = 200.0


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A round obstacle: ``center`` ``(x, y)`` (m), ``radius`` (m), 3-D ``height`` (m, ``None``: the radius)."""

    center: tuple[float, float]
    radius: float
    height: float | None = None


@dataclasses.dataclass(frozen=True)
class Subgoal:
    """A subgoal of the plan: ``position`` ``(x, y)`` (m), reached within ``tolerance`` (m)."""

    position: tuple[float, float]
    tolerance: float = 0.5


@dataclasses.dataclass(frozen=True)
class Targets:
    """The physical targets' law and, optionally, their placements ``((x, y), ...)`` (m), one per subgoal."""

    stiffness: float = 40.0
    max_force: float = 120.0
    damping: float = 20.0
    placements: tuple[tuple[float, float], ...] | None = None
    switching_width: float = 0.1


@dataclasses.dataclass(frozen=True)
class Tune:
    """How target placements are tuned; see the module docstring."""

    method: str = "adam"
    starts: int = 8
    iters: int = 20
    seed: int = 0
    learning_rate: float = 0.05
    spread: float = 1.0
    clip: float = 1.0
    w_progress: float = 1.0
    w_channel: float = 10.0
    w_obstacle: float = 10.0
    w_tilt: float = 0.1
    w_time: float = 0.1
    w_effort: float = 0.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``terrain`` is ``None`` in 2-D; ``path`` is the absolute file it came from, if any."""

    schema: int
    name: str
    dim: int
    sim: Sim
    vehicle: Vehicle
    terrain: Terrain | None
    channel: Channel
    obstacles: tuple[Obstacle, ...]
    subgoals: tuple[Subgoal, ...]
    targets: Targets
    tune: Tune
    path: Path | None = None
    uncertainty: uncertainty_lib.Uncertainty | None = None

    @property
    def placements(self) -> np.ndarray:
        """``(n_subgoals, 2)`` float64 target placements (m): ``targets.placements`` or the subgoal positions."""
        points = self.targets.placements
        if points is None:
            points = [s.position for s in self.subgoals]
        return np.asarray(points, np.float64).reshape(-1, 2)


# -- value checkers -----------------------------------------------------------
#
# A checker is called as ``check(problems, key, value)`` and returns the
# converted value, or _BAD after recording a problem; ``check.expected``
# describes what it accepts (for "missing" messages).

_BAD = object()
_REQUIRED = object()


class _Problems(list):
    def add(self, key, message):
        self.append(Problem(key, message))


def _quote(choices):
    return ", ".join(repr(c) for c in choices)


def _found(value) -> str:
    """``value`` as a TOML user sees it: its type and, for scalars, itself."""
    if isinstance(value, bool):
        return f"a boolean ({'true' if value else 'false'})"
    if isinstance(value, int):
        return f"an integer ({value})"
    if isinstance(value, float):
        return f"a float ({value!r})"
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + "..."
        return f"a string ({text!r})"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"a date/time ({value})"


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class _Number:
    """A finite number, optionally bounded: ``gt``/``ge`` below, ``le`` above."""

    def __init__(self, *, gt=None, ge=None, le=None, unit=""):
        self.gt, self.ge, self.le, self.unit = gt, ge, le, unit
        if gt is not None and le is not None:
            self.expected = f"a number in ({gt:g}, {le:g}]"
        elif gt is not None:
            self.expected = f"a number > {gt:g}"
        elif ge is not None:
            self.expected = f"a number >= {ge:g}"
        else:
            self.expected = "a number"
        if unit:
            self.expected += f" ({unit})"

    def __call__(self, problems, key, value):
        if not _is_number(value):
            problems.add(key, f"expected a number, found {_found(value)}")
            return _BAD
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            problems.add(key, f"expected a finite number, found {value!r}")
            return _BAD
        if (
            (self.gt is not None and not x > self.gt)
            or (self.ge is not None and not x >= self.ge)
            or (self.le is not None and not x <= self.le)
        ):
            problems.add(key, f"expected {self.expected}, found {value!r}")
            return _BAD
        return x


class _Integer:
    """An integer >= ``ge`` (and <= ``le``), or any of ``choices``."""

    def __init__(self, *, ge=None, le=None, choices=None, expected=None):
        self.ge, self.le, self.choices = ge, le, choices
        if expected is not None:
            self.expected = expected
        elif choices is not None:
            self.expected = f"one of {_quote(choices)}"
        elif ge is not None and le is not None:
            self.expected = f"an integer from {ge} to {le:,}"
        elif ge is not None:
            self.expected = f"an integer >= {ge}"
        else:
            self.expected = "an integer"

    def __call__(self, problems, key, value):
        if isinstance(value, bool) or not isinstance(value, int):
            problems.add(key, f"expected {self.expected}, found {_found(value)}")
            return _BAD
        if (
            (self.ge is not None and value < self.ge)
            or (self.le is not None and value > self.le)
            or (self.choices is not None and value not in self.choices)
        ):
            problems.add(key, f"expected {self.expected}, found {value}")
            return _BAD
        return value


class _Bool:
    expected = "a boolean (true or false)"

    def __call__(self, problems, key, value):
        if not isinstance(value, bool):
            problems.add(key, f"expected {self.expected}, found {_found(value)}")
            return _BAD
        return value


class _String:
    """A non-empty string, or one of ``choices``."""

    def __init__(self, *, choices=None, what="a non-empty string"):
        self.choices = choices
        self.expected = f"one of {_quote(choices)}" if choices else what

    def __call__(self, problems, key, value):
        if not isinstance(value, str):
            problems.add(key, f"expected {self.expected}, found {_found(value)}")
            return _BAD
        if self.choices is not None and value not in self.choices:
            close = _closest(value, self.choices)
            hint = f" (did you mean {close!r}?)" if close else ""
            problems.add(key, f"expected one of {_quote(self.choices)}, found {value!r}{hint}")
            return _BAD
        if not value.strip():
            problems.add(key, f"expected {self.expected}, found {'an empty string' if not value else _found(value)}")
            return _BAD
        return value


class _Pair:
    """An array of exactly 2 numbers, each checked by ``element``."""

    def __init__(self, element=None, *, names="x, y", ordered=False):
        self.element, self.names, self.ordered = element or _Number(), names, ordered
        self.expected = f"an array of 2 numbers [{names}]"

    def __call__(self, problems, key, value):
        if not isinstance(value, list):
            problems.add(key, f"expected {self.expected}, found {_found(value)}")
            return _BAD
        if len(value) != 2:
            problems.add(key, f"expected {self.expected}, found an array of {len(value)}")
            return _BAD
        items = [self.element(problems, f"{key}[{i}]", v) for i, v in enumerate(value)]
        if any(v is _BAD for v in items):
            return _BAD
        if self.ordered and items[0] > items[1]:
            problems.add(key, f"expected [{self.names}] with min <= max, found [{items[0]!r}, {items[1]!r}]")
            return _BAD
        return tuple(items)


class _Points:
    """An array of points ``[[x, y], ...]``: at least ``min_points``, consecutive ones distinct if ``distinct``."""

    def __init__(self, *, min_points=1, distinct=False):
        self.min_points, self.distinct = min_points, distinct
        self.expected = f"an array of at least {min_points} points [[x, y], ...]"

    def __call__(self, problems, key, value):
        if not isinstance(value, list):
            problems.add(key, f"expected {self.expected}, found {_found(value)}")
            return _BAD
        if len(value) < self.min_points:
            n = len(value)
            problems.add(key, f"expected {self.expected}, found {n} point{'' if n == 1 else 's'}")
            return _BAD
        point = _Pair()
        points = [point(problems, f"{key}[{i}]", v) for i, v in enumerate(value)]
        if any(p is _BAD for p in points):
            return _BAD
        if self.distinct:
            repeated = [i for i in range(1, len(points)) if points[i] == points[i - 1]]
            for i in repeated:
                problems.add(
                    f"{key}[{i}]", f"expected a point distinct from the previous one, found {list(points[i])} again"
                )
            if repeated:
                return _BAD
        return tuple(points)


class _Key(NamedTuple):
    name: str
    check: Any
    default: Any = _REQUIRED


_POSITIVE = _Number(gt=0)
_NON_NEGATIVE = _Number(ge=0)

_TOP = (
    "schema",
    "name",
    "dim",
    "sim",
    "vehicle",
    "terrain",
    "channel",
    "obstacles",
    "subgoals",
    "targets",
    "tune",
    "uncertainty",
)
_TOP_SCALARS = (
    _Key("schema", _Integer(expected=f"an integer, the format version ({SCHEMA_VERSION})")),
    _Key("name", _String()),
    _Key("dim", _Integer(choices=(2, 3))),
)
_SIM = (
    _Key("dt", _Number(gt=0, unit="s"), 0.001),
    _Key("duration", _Number(gt=0, unit="s"), 30.0),
    _Key("sample_every", _Integer(ge=1), None),
    _Key("settle", _Number(ge=0, unit="s"), 1.0),
    _Key("drag", _NON_NEGATIVE, 0.0),
    _Key("precision", _String(choices=PRECISIONS), "float32"),
)
_VEHICLE = (
    _Key("kind", _String(choices=KINDS_2D + KINDS_3D)),
    _Key("start", _Pair()),
    _Key("heading", _Number(unit="rad"), 0.0),
    _Key("tip_over_deg", _Number(gt=0, le=180), 45.0),
)
_TERRAIN = (
    _Key("source", _String(choices=SOURCES)),
    _Key("file", _String(what="a file path"), None),
    _Key("size", _Pair(_POSITIVE), (20.0, 12.0)),
    _Key("height", _Number(ge=0, unit="m"), 0.4),
    _Key("seed", _Integer(ge=0), 1),
    _Key("n_bumps", _Integer(ge=1), None),
    _Key("n_rocks", _Integer(ge=0), 10),
    _Key("rock_radius", _Pair(_POSITIVE, names="min, max", ordered=True), (0.1, 0.3)),
    _Key("origin", _Pair(names="x0, y0"), None),
    _Key("spacing", _Number(gt=0, unit="m"), None),
    _Key("ball_radius", _Number(gt=0, unit="m"), None),
    _Key("meshing", _String(choices=MESHINGS), None),  # default depends on the source
    _Key("stiffness", _POSITIVE, 1.0e5),
    _Key("damping", _NON_NEGATIVE, 600.0),
    _Key("friction", _NON_NEGATIVE, 0.8),
    _Key("rolling_resistance", _NON_NEGATIVE, 0.02),
    _Key("slip_velocity", _POSITIVE, 0.01),
)
_CHANNEL = (
    _Key("centerline", _Points(min_points=2, distinct=True)),
    _Key("half_width", _Number(gt=0, unit="m")),
    _Key("safety_distance", _NON_NEGATIVE, 0.2),
    _Key("ball_radius", _Number(gt=0, unit="m"), None),
    _Key("stiffness", _POSITIVE, 2.0e4),
    _Key("damping", _NON_NEGATIVE, 200.0),
)
_OBSTACLE = (
    _Key("center", _Pair()),
    _Key("radius", _Number(gt=0, unit="m")),
    _Key("height", _Number(gt=0, unit="m"), None),
)
_SUBGOAL = (
    _Key("position", _Pair()),
    _Key("tolerance", _Number(gt=0, unit="m"), 0.5),
)
_TARGETS = (
    _Key("stiffness", _POSITIVE, 40.0),
    _Key("max_force", _POSITIVE, 120.0),
    _Key("damping", _NON_NEGATIVE, 20.0),
    _Key("placements", _Points(min_points=1), None),
    _Key("switching_width", _POSITIVE, 0.1),
)
_TUNE = (
    _Key("method", _String(choices=METHODS), "adam"),
    _Key("starts", _Integer(ge=1), 8),
    _Key("iters", _Integer(ge=1), 20),
    _Key("seed", _Integer(ge=0), 0),
    _Key("learning_rate", _POSITIVE, 0.05),
    _Key("spread", _NON_NEGATIVE, 1.0),
    _Key("clip", _NON_NEGATIVE, 1.0),
    _Key("w_progress", _NON_NEGATIVE, 1.0),
    _Key("w_channel", _NON_NEGATIVE, 10.0),
    _Key("w_obstacle", _NON_NEGATIVE, 10.0),
    _Key("w_tilt", _NON_NEGATIVE, 0.1),
    _Key("w_time", _NON_NEGATIVE, 0.1),
    _Key("w_effort", _NON_NEGATIVE, 0.0),
)


# -- reading ------------------------------------------------------------------


def _join(prefix, name):
    return f"{prefix}.{name}" if prefix else name


def _closest(name, valid):
    """The valid name nearest ``name`` (difflib, else one that is a prefix of the other), or ``None``."""
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    if close:
        return close[0]
    prefixes = [v for v in valid if min(len(v), len(name)) >= 3 and (name.startswith(v) or v.startswith(name))]
    return prefixes[0] if prefixes else None


def _unknown(name, valid, extra=""):
    close = _closest(name, valid)
    if close:
        return f"unknown key {name!r}; did you mean {close!r}?"
    return f"unknown key {name!r}; valid keys: {', '.join(valid)}{extra}"


def _read_table(problems, key, raw, keys, *, allow_extra=False):
    """Check a table against ``keys``: ``(values, extra)`` (``None`` when it is not a table).

    ``values`` maps every key name to its checked value, its default, or
    ``_BAD``; ``extra`` holds unknown keys when ``allow_extra`` (else they are problems).
    """
    if not isinstance(raw, dict):
        if isinstance(raw, list) and raw and all(isinstance(item, dict) for item in raw):
            problems.add(key, f"expected a table ([{key}]), found an array of tables ([[{key}]])")
        else:
            problems.add(key, f"expected a table, found {_found(raw)}")
        return None, {}
    by_name = {k.name: k for k in keys}
    values, extra = {}, {}
    for name, value in raw.items():
        if name in by_name:
            values[name] = by_name[name].check(problems, _join(key, name), value)
        elif allow_extra:
            extra[name] = value
        else:
            problems.add(_join(key, name), _unknown(name, by_name))
    for k in keys:
        if k.name not in raw:
            if k.default is _REQUIRED:
                problems.add(_join(key, k.name), f"missing (required); expected {k.check.expected}")
                values[k.name] = _BAD
            else:
                values[k.name] = k.default
    return values, extra


def _ok(values):
    return values is not None and not any(v is _BAD for v in values.values())


def _read_list(problems, key, raw, keys):
    """Check an array of tables: a list of ``values`` dicts (``None`` entries for non-tables), or ``None``."""
    if not isinstance(raw, list):
        shown = f"a table ([{key}])" if isinstance(raw, dict) else _found(raw)
        problems.add(key, f"expected an array of tables ([[{key}]]), found {shown}")
        return None
    return [_read_table(problems, f"{key}[{i}]", item, keys)[0] for i, item in enumerate(raw)]


def _spec_defaults(kind):
    """``{field: default}`` of the spec dataclass of a vehicle kind (imports mass_net, hence JAX)."""
    from mass_net import vehicles

    spec = {
        "train": vehicles.TrainSpec,
        "rover6": vehicles.Rover6Spec,
        "rigid6": vehicles.Rover6Spec,
        "tracked": vehicles.TrackedSpec,
    }[kind]
    fields = {f.name: f.default for f in dataclasses.fields(spec)}
    if kind == "rigid6":
        fields.pop("locked", None)
    return fields


def _read_params(problems, kind, extra):
    """Check the kind-specific vehicle parameters against the kind's spec fields."""
    if not extra:
        return {}
    defaults = _spec_defaults(kind)
    valid = [k.name for k in _VEHICLE] + list(defaults)
    params = {}
    for name, value in extra.items():
        key = f"vehicle.{name}"
        if name not in defaults:
            if kind == "rigid6" and name == "locked":
                problems.add(key, "not a rigid6 parameter: rigid6 is rover6 with its joints always locked")
            else:
                problems.add(key, _unknown(name, valid, extra=f" (the last {len(defaults)} are {kind} parameters)"))
            continue
        default = defaults[name]
        if isinstance(default, bool):
            check = _Bool()
        elif isinstance(default, int):
            check = _Integer(ge=1, le=MAX_VEHICLE_COUNT)
        elif isinstance(default, float):
            # a zero mass cannot move and a zero slip velocity divides: those must be positive
            positive = name.endswith("_mass") or name == "slip_velocity"
            check = _Number(gt=0) if positive else _Number(ge=0)
        else:
            check = _String()
        checked = check(problems, key, value)
        if checked is not _BAD:
            params[name] = checked
    return params


def _distance_to_polyline(point, line):
    """Distance (m) from ``point`` to the polyline through ``line``."""
    px, py = point
    best = math.inf
    for (ax, ay), (bx, by) in itertools.pairwise(line):
        dx, dy = bx - ax, by - ay
        t = min(max(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
        best = min(best, math.hypot(px - ax - t * dx, py - ay - t * dy))
    return best


def _check_in_channel(problems, key, point, channel):
    if point is _BAD or not _ok(channel):
        return
    distance = _distance_to_polyline(point, channel["centerline"])
    half_width = channel["half_width"]
    if distance > half_width:
        problems.add(
            key,
            f"({point[0]:g}, {point[1]:g}) is {distance:.3g} m from the channel centerline, "
            f"outside the channel (channel.half_width = {half_width:g} m)",
        )


def _check_terrain_file(problems, values, folder):
    """Resolve ``terrain.file`` against ``folder``; for mesh and heightfield, check it exists and fits."""
    source, file = values["source"], values["file"]
    if file is _BAD:
        return
    if file is not None:
        path = Path(os.path.abspath(folder / Path(file).expanduser()))
        values["file"] = path
    if source not in ("mesh", "heightfield"):
        return
    if file is None:
        problems.add("terrain.file", f"missing (required for source = {source!r}); expected a file path")
        values["file"] = _BAD
        return
    suffix = path.suffix.lower()
    if source == "heightfield":
        if suffix not in (".npz", ".npy"):
            problems.add("terrain.file", f"expected a .npz or .npy heightfield, found {file!r}")
            values["file"] = _BAD
            return
        if suffix == ".npy" and values["spacing"] is None:
            problems.add(
                "terrain.spacing", f"missing (required for the .npy heightfield {file!r}); expected a number > 0 (m)"
            )
            values["spacing"] = _BAD
    elif suffix not in _MESH_SUFFIXES and not _trimesh_reads(suffix):
        problems.add(
            "terrain.file",
            f"expected a mesh file trimesh reads (.obj, .stl, .ply, .off, .glb, .gltf, ...), found {file!r}",
        )
        values["file"] = _BAD
        return
    if not path.is_file():
        what = "is a folder, not a file" if path.is_dir() else "does not exist"
        problems.add("terrain.file", f"{str(path)!r} {what} (from {file!r}, relative to {str(folder)!r})")
        values["file"] = _BAD
        return
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = sorted(data.files)
        except Exception as error:
            problems.add("terrain.file", f"{str(path)!r} could not be read as .npz: {type(error).__name__}: {error}")
            values["file"] = _BAD
            return
        needed = ["z"] if values["spacing"] is not None else ["z", "spacing"]
        missing = [a for a in needed if a not in arrays]
        if missing:
            problems.add(
                "terrain.file", f"expected a .npz with arrays {_quote(needed)}, found arrays {_quote(arrays) or 'none'}"
            )
            values["file"] = _BAD


def _trimesh_reads(suffix):
    import trimesh

    return suffix.lstrip(".") in trimesh.available_formats()


def _read_terrain(problems, raw, folder):
    values, _ = _read_table(problems, "terrain", raw, _TERRAIN)
    if values is None:
        return None
    if values["source"] is not _BAD:
        _check_terrain_file(problems, values, folder)
        if values["meshing"] is None:
            values["meshing"] = "dynamic" if values["source"] == "mesh" else "direct"
        elif values["source"] == "mesh" and values["meshing"] == "direct":
            problems.add("terrain.meshing", "expected 'dynamic' for a mesh (only heightfields can be placed directly)")
            values["meshing"] = _BAD
    return Terrain(**values) if _ok(values) else None


def from_dict(raw: dict, *, path=None) -> Scenario:
    """A :class:`Scenario` from the parsed TOML ``raw``; ``path``: the file it came from (for messages and paths).

    Raises:
      ScenarioError: listing every problem found.
    """
    problems = _Problems()
    file = None if path is None else Path(os.path.abspath(Path(path).expanduser()))
    folder = file.parent if file is not None else Path.cwd()
    if not isinstance(raw, dict):
        raise ScenarioError(file, [Problem("", f"expected a table of keys, found {_found(raw)}")])

    for name in raw:
        if name not in _TOP:
            problems.add(name, _unknown(name, _TOP))
    top, _ = _read_table(problems, "", {k: raw[k] for k in raw if k in ("schema", "name", "dim")}, _TOP_SCALARS)
    if top["schema"] is not _BAD and top["schema"] != SCHEMA_VERSION:
        problems.add("schema", f"unsupported schema version {top['schema']} (this physplan reads {SCHEMA_VERSION})")
    dim = top["dim"]

    sim, _ = _read_table(problems, "sim", raw.get("sim", {}), _SIM)
    if _ok(sim):
        if not sim["dt"] < sim["duration"]:
            problems.add("sim.dt", f"expected dt < duration ({sim['duration']!r} s), found {sim['dt']!r} s")
        elif (steps := round(sim["duration"] / sim["dt"])) > MAX_STEPS:
            problems.add(
                "sim.duration",
                f"duration {sim['duration']!r} s at dt {sim['dt']!r} s is {steps:,} steps; at most {MAX_STEPS:,}",
            )
        if (settle_steps := round(sim["settle"] / sim["dt"])) > MAX_STEPS:
            problems.add(
                "sim.settle",
                f"settle {sim['settle']!r} s at dt {sim['dt']!r} s is {settle_steps:,} steps; at most {MAX_STEPS:,}",
            )

    if "vehicle" in raw:
        vehicle, extra = _read_table(problems, "vehicle", raw["vehicle"], _VEHICLE, allow_extra=True)
    else:
        problems.add("vehicle", "missing (required); expected a [vehicle] table with kind and start")
        vehicle, extra = None, {}
    if vehicle is not None:
        kind = vehicle["kind"]
        if kind is not _BAD:
            vehicle["params"] = _read_params(problems, kind, extra)
            if dim == 3 and kind in KINDS_2D:
                problems.add(
                    "vehicle.kind", f"{kind!r} is a planar vehicle (dim = 2); 3-D vehicles: {_quote(KINDS_3D)}"
                )
            elif dim == 2 and kind in KINDS_3D:
                problems.add(
                    "vehicle.kind", f"{kind!r} is a 3-D vehicle (dim = 3); the planar vehicle is {_quote(KINDS_2D)}"
                )

    terrain = None
    if "terrain" in raw:
        if dim == 2:
            problems.add("terrain", "terrain is for 3-D scenarios (dim = 3); remove [terrain] or set dim = 3")
        else:
            terrain = _read_terrain(problems, raw["terrain"], folder)
    elif dim == 3:
        problems.add(
            "terrain",
            f"missing (required when dim = 3); expected a [terrain] table with a source, one of {_quote(SOURCES)}",
        )

    if "channel" in raw:
        channel, _ = _read_table(problems, "channel", raw["channel"], _CHANNEL)
    else:
        problems.add("channel", "missing (required); expected a [channel] table with centerline and half_width")
        channel = None
    if vehicle is not None:
        _check_in_channel(problems, "vehicle.start", vehicle["start"], channel)

    obstacles = _read_list(problems, "obstacles", raw["obstacles"], _OBSTACLE) if "obstacles" in raw else []

    if "subgoals" in raw:
        subgoals = _read_list(problems, "subgoals", raw["subgoals"], _SUBGOAL)
        if subgoals == []:
            problems.add("subgoals", "expected at least one [[subgoals]] table, found none")
    else:
        problems.add("subgoals", "missing (required); expected at least one [[subgoals]] table with a position")
        subgoals = None
    for i, subgoal in enumerate(subgoals or []):
        if subgoal is not None:
            _check_in_channel(problems, f"subgoals[{i}].position", subgoal["position"], channel)

    targets, _ = _read_table(problems, "targets", raw.get("targets", {}), _TARGETS)
    if targets is not None and targets["placements"] is not None and targets["placements"] is not _BAD and subgoals:
        n, m = len(targets["placements"]), len(subgoals)
        if n != m:
            problems.add(
                "targets.placements",
                f"{n} placement{'' if n == 1 else 's'} for {m} subgoal{'' if m == 1 else 's'}; "
                "expected one [x, y] per subgoal",
            )

    tune, _ = _read_table(problems, "tune", raw.get("tune", {}), _TUNE)

    uncertainty = None
    if "uncertainty" in raw and dim in (2, 3):
        uncertainty, found = uncertainty_lib.read(raw["uncertainty"], dim=dim)
        for key, message in found:
            problems.add(key, message)

    if problems:
        raise ScenarioError(file, problems)
    return Scenario(
        schema=top["schema"],
        name=top["name"],
        dim=dim,
        sim=Sim(**sim),
        vehicle=Vehicle(**vehicle),
        terrain=terrain,
        channel=Channel(**channel),
        obstacles=tuple(Obstacle(**o) for o in obstacles),
        subgoals=tuple(Subgoal(**s) for s in subgoals),
        targets=Targets(**targets),
        tune=Tune(**tune),
        path=file,
        uncertainty=uncertainty,
    )


def loads(text: str, *, path=None) -> Scenario:
    """A :class:`Scenario` from TOML ``text``; ``path``: the file it came from (relative paths resolve
    against its folder, default the current one; used in messages).

    Raises:
      ScenarioError: a TOML syntax error (with its line and column), or every problem of the scenario.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(path, [Problem("", f"invalid TOML: {error}")]) from None
    return from_dict(raw, path=path)


def read_toml(path) -> dict:
    """The parsed TOML file ``path``.

    Raises:
      ScenarioError: a missing or unreadable file, not UTF-8, or invalid TOML (with its line and column).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(path, [Problem("", "no such file")]) from None
    except IsADirectoryError:
        raise ScenarioError(path, [Problem("", "is a folder, not a TOML file")]) from None
    except OSError as error:
        raise ScenarioError(path, [Problem("", f"could not be read: {error.strerror or error}")]) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError(path, [Problem("", f"not UTF-8 text (TOML files are UTF-8): {error}")]) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(path, [Problem("", f"invalid TOML: {error}")]) from None


def load(path) -> Scenario:
    """Read and validate the scenario file ``path``.

    Raises:
      ScenarioError: a missing or unreadable file, invalid TOML, or every problem of the scenario.
    """
    return from_dict(read_toml(path), path=path)


# -- writing ------------------------------------------------------------------


def _plain(value):
    """``value`` as TOML data: tuples to lists, paths to strings, ``None`` fields dropped."""
    if dataclasses.is_dataclass(value):
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if getattr(value, f.name) is not None
        }
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


_NUMBER_ARRAY = re.compile(r"\[\n((?:[ ]+[-+]?[0-9][0-9.eE+-]*,\n)+)[ ]*\]")


def _compact(text):
    """tomli_w's TOML with each array of numbers on one line (``[x, y]``), if that reads back the same."""
    compact = _NUMBER_ARRAY.sub(lambda m: f"[{', '.join(m[1].replace(',', ' ').split())}]", text)
    return compact if tomllib.loads(compact) == tomllib.loads(text) else text


def to_dict(scenario: Scenario, *, relative_to=None) -> dict:
    """The TOML form of ``scenario``, every key written (``None`` ones omitted).

    ``from_dict(to_dict(s), path=s.path) == s``. The terrain file is written
    absolute, or relative to the folder ``relative_to`` when given.
    """
    vehicle = _plain(scenario.vehicle)
    vehicle.update(vehicle.pop("params", {}))
    out = {
        "schema": scenario.schema,
        "name": scenario.name,
        "dim": scenario.dim,
        "sim": _plain(scenario.sim),
        "vehicle": vehicle,
    }
    if scenario.terrain is not None:
        terrain = _plain(scenario.terrain)
        if scenario.terrain.file is not None and relative_to is not None:
            try:
                terrain["file"] = Path(os.path.relpath(scenario.terrain.file, os.path.abspath(relative_to))).as_posix()
            except ValueError:  # another drive (Windows): keep it absolute
                pass
        out["terrain"] = terrain
    out["channel"] = _plain(scenario.channel)
    if scenario.obstacles:
        out["obstacles"] = _plain(scenario.obstacles)
    out["subgoals"] = _plain(scenario.subgoals)
    out["targets"] = _plain(scenario.targets)
    out["tune"] = _plain(scenario.tune)
    if scenario.uncertainty is not None:
        out["uncertainty"] = uncertainty_lib.to_dict(scenario.uncertainty)
    return out


def with_placements(scenario: Scenario, placements) -> Scenario:
    """``scenario`` with ``targets.placements`` set to ``placements`` ``(n_subgoals, 2)`` (m), finite.

    Raises:
      ScenarioError: on a wrong shape or non-finite values.
    """
    points = np.asarray(placements, dtype=np.float64)
    expected = (len(scenario.subgoals), 2)
    if points.shape != expected:
        raise ScenarioError(
            scenario.path, [Problem("targets.placements", f"expected shape {expected}, found {points.shape}")]
        )
    if not np.all(np.isfinite(points)):
        raise ScenarioError(
            scenario.path, [Problem("targets.placements", f"expected finite numbers, found {points.tolist()}")]
        )
    placements = tuple((float(x), float(y)) for x, y in points)
    return dataclasses.replace(scenario, targets=dataclasses.replace(scenario.targets, placements=placements))


def dump(scenario: Scenario, path, *, placements=None) -> None:
    """Write ``scenario`` to the TOML file ``path``, atomically.

    Through :func:`mass_net.files.write_atomic`: ``path`` is either the old
    file or the whole new one (a missing folder is made). ``placements``
    ``(n_subgoals, 2)`` (m), when given, replaces ``targets.placements``. The
    terrain file is written relative to the new file's folder.

    Raises:
      ScenarioError: bad ``placements``, or the file could not be written.
    """
    if placements is not None:
        scenario = with_placements(scenario, placements)
    path = Path(os.path.abspath(Path(path).expanduser()))
    data = to_dict(scenario, relative_to=path.parent)
    header = f"# physplan scenario, schema {SCHEMA_VERSION} (written by planning.scenario.dump)\n"
    try:
        write_atomic(path, header + _compact(tomli_w.dumps(data)))
    except OSError as error:
        raise ScenarioError(path, [Problem("", f"could not be written: {error}")]) from error
