"""Native CPU kernels behind ``jax.ffi``: the rigid terrain contact of rolling wheels, written for the machine.

:class:`~mass_net.contacts.TerrainContact` built with ``native=True`` runs its
exact law for towed rolling wheels through the XLA FFI custom call of
``mass_net/kernels/contact.cc`` instead of its XLA program, where it can (see
:func:`supports`); the XLA path stays the reference that the tests compare
the kernel with, and the path every other case, accelerators included, runs.

The kernel does what :meth:`~mass_net.contacts.TerrainContact.pair_terms`
and the rolling law do: each wheel's cell row of candidates, the overlap of
every candidate, the ``nearest`` deepest (the order of
:func:`~mass_net.contacts.largest`), the exact rolling law on them, summed in
that order, with the overflow test. Each rollout is computed alone, 16
rollouts to a vector, the last block padded: a rollout's result does not
depend on its batch (bitwise). It rounds as XLA CPU's program nearly does: its
``rsqrt`` (the hardware estimate and one Newton step) and FMAs where the
compiler contracts multiply-adds (``mass_net/kernels/contact.cc`` asks GCC for
it; LLVM contracts them in XLA's program): rover6's wheel forces on hills
within 6e-8 of XLA's (72 % of them to the bit; 7e-6 and 9 % with every product
rounded and 1/sqrt), the positions after 100 steps on hills XLA's to the bit
here. After 1,000 steps on hills the contacts' chaos amplifies what is left to
about 3e-4 (XLA float32 and float64 part by 4e-4 there).

:class:`~planning.obstacles.GeneralizedObstacles` built with ``native=True``
(the planar train's contact: its hull balls against the channel's border
balls and the rocks) runs its exact buttress law through the custom call of
``mass_net/kernels/obstacles.cc`` (:func:`obstacle_forces`), which rounds as
XLA CPU's program does (the hardware ``rsqrt`` estimate and one Newton step,
FMAs where LLVM contracts them): on an x86 CPU with AVX2 and FMA its forces
are XLA's to the bit.

**Building.** The first use compiles the source with the system's C++
compiler (``$CXX``, else ``c++``/``g++``) against jaxlib's FFI headers
(``jax.ffi.include_dir()``), ``-O3 -march=native``, into
``$PHYSPLAN_NATIVE_DIR`` (default ``~/.cache/physplan/native``), one library
per source, flags, compiler and jaxlib version (written atomically, so
concurrent processes are safe), and registers it with XLA. Without a
compiler, :func:`available` is false, :func:`reason` says why, and the
contact warns once and runs its XLA path.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "FLAGS",
    "OBSTACLES_TARGET",
    "SOURCE",
    "TARGET",
    "available",
    "export",
    "library_path",
    "obstacle_forces",
    "reason",
    "rolling_contact",
]

SOURCE = Path(__file__).resolve().parent / "kernels" / "contact.cc"
HEADERS = (SOURCE.parent / "rolling_law.h",)  # the wheel law, shared with benchmarks/limit/rover_step.c
TARGET = "physplan_rolling_contact"
#: The generalized obstacles' buttress law (the planar train's contact), :func:`obstacle_forces`.
OBSTACLES_SOURCE = SOURCE.parent / "obstacles.cc"
OBSTACLES_TARGET = "physplan_obstacles"
#: Every kernel the first use builds and registers: (source, handler symbol, FFI target).
KERNELS = (
    (SOURCE, "PhysplanRollingContact", TARGET),
    (OBSTACLES_SOURCE, "PhysplanObstacles", OBSTACLES_TARGET),
)
#: The kernel's compiler flags. ``-fno-math-errno -fno-trapping-math`` let the compiler vectorise the law's
#: ``sqrt`` and divisions (with them, GCC 12 left its loop scalar: the kernel was 2x slower than XLA's program);
#: ``-ffp-contract=off`` keeps every product rounded as the source writes it (contact.cc asks for contraction itself).
FLAGS = (
    "-O3",
    "-march=native",
    "-mprefer-vector-width=512",
    "-fopenmp-simd",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-ffp-contract=off",
    "-std=c++17",
    "-shared",
    "-fPIC",
    "-w",
)


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def library_path(compiler: str, source: Path = SOURCE) -> Path:
    """Where the library of ``source`` built by ``compiler`` lives: named by a digest of the source, flags, compiler,
    jaxlib."""
    import jaxlib

    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    digest = hashlib.sha256()
    sources = [source.read_bytes(), *(h.read_bytes() for h in HEADERS)]
    for part in (*sources, " ".join(FLAGS).encode(), version.encode(), jaxlib.__version__.encode()):
        digest.update(part)
    folder = Path(os.environ.get("PHYSPLAN_NATIVE_DIR") or Path.home() / ".cache" / "physplan" / "native")
    return folder / f"{source.stem}-{digest.hexdigest()[:16]}.so"


def _build(compiler: str, target: Path, source: Path = SOURCE) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        cmd = [compiler, *FLAGS, f"-I{jax.ffi.include_dir()}", str(source), "-o", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"{Path(compiler).name} failed on {source.name}: {done.stderr.strip()[-400:]}")
        os.replace(out, target)  # atomic: a concurrent build of the same library writes the same bytes


@functools.cache
def _load() -> str | None:
    """Build (once) and register the kernel; ``None`` when it is ready, else the reason it is not."""
    if jax.default_backend() != "cpu":
        return f"the native contact is a CPU kernel; the backend is {jax.default_backend()}"
    compiler = _compiler()
    if compiler is None:
        return "no C++ compiler found ($CXX, c++, g++ or clang++)"
    try:
        for source, symbol, target in KERNELS:
            path = library_path(compiler, source)
            if not path.is_file():
                _build(compiler, path, source)
            library = ctypes.cdll.LoadLibrary(str(path))
            jax.ffi.register_ffi_target(target, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        return f"the native contact could not be built or loaded: {exc}"
    return None


def reason() -> str | None:
    """Why the native kernel cannot run here (``None``: it can)."""
    return _load()


def available() -> bool:
    """Whether the native kernel is built and registered (building it on the first call)."""
    return _load() is None


@functools.cache
def warn_unavailable() -> None:
    """One warning per process that the XLA path runs instead."""
    warnings.warn(f"physplan: {reason()}; the contact runs its XLA path", RuntimeWarning, stacklevel=3)


def export(fn, *args):
    """``jax.export.export(jax.jit(fn))(*args)`` allowing the kernel's custom call: a program that runs it can be
    serialized (the cache folder's programs, :mod:`planning.cache`); it runs where the kernel is registered
    (this module builds and registers it on import of a world that uses it)."""
    checks = [jax.export.DisabledSafetyCheck.custom_call(target) for _, _, target in KERNELS]
    return jax.export.export(jax.jit(fn), disabled_checks=checks)(*args)


def rolling_contact(xw, vw, axle, cells, rows, radii, *, nearest, law):
    """``(force, normal, crowded)`` of the native kernel for rolling wheels.

    Args:
      xw, vw: ``(3, n_wheels, *batch)`` float32 positions and velocities of the wheels (kernel layout).
      axle: ``(3, n_wheels, *batch)`` each wheel's axle vector (its ``axles`` masses' difference).
      cells: ``(n_wheels, *batch)`` int32, each wheel's cell (the grid's outside row where off the grid).
      rows: ``(n_cells + 1, 5, capacity)`` float32, :meth:`~mass_net.contacts.TerrainContact.rows`.
      radii: ``(n_wheels,)`` float32.
      nearest: the law runs on this many deepest overlaps.
      law: ``stiffness``, ``damping``, ``friction``, ``rolling_resistance``, ``slip_velocity`` (numbers or
        scalars, traced ones included: a bound world's).

    Returns the force on each wheel ``(3, n_wheels, *batch)`` (N), its total normal force
    ``(n_wheels, *batch)`` (N) and ``crowded`` ``(n_wheels, *batch)`` int32: 1 where a candidate beyond the
    ``nearest`` touches or the wheel is under its cell's floor (the overflow flag's cases).
    """
    out = (
        jax.ShapeDtypeStruct(xw.shape, jnp.float32),
        jax.ShapeDtypeStruct(xw.shape[1:], jnp.float32),
        jax.ShapeDtypeStruct(xw.shape[1:], jnp.int32),
    )
    call = jax.ffi.ffi_call(TARGET, out, vmap_method="sequential")
    return call(
        xw,
        vw,
        axle,
        cells.astype(jnp.int32),
        rows,
        jnp.asarray(radii, jnp.float32),
        jnp.stack([jnp.asarray(law[k], jnp.float32) for k in _ROLLING_LAW]),
        nearest=np.int32(nearest),
    )


#: The rolling law's coefficients in the kernel's order (an operand: numbers or a bound world's traced scalars).
_ROLLING_LAW = ("stiffness", "damping", "friction", "rolling_resistance", "slip_velocity")


def obstacle_forces(xw, vw, cells, table, centers, radii, hull_radii, law):
    """The force on each hull ball ``(2, n_hull, *batch)`` (N) of the native kernel of the generalized obstacles.

    Args:
      xw, vw: ``(2, n_hull, *batch)`` float32 horizontal positions and velocities of the hull balls.
      cells: ``(n_hull, *batch)`` int32, each hull ball's cell of the obstacles' grid (its outside row off it).
      table: ``(n_cells + 1, capacity)`` int32, the grid's candidate lists (the padding index: the far ball).
      centers, radii: ``(2, n_balls + 1)`` and ``(n_balls + 1,)`` float32, the obstacle balls and the far ball.
      hull_radii: ``(n_hull,)`` float32.
      law: ``(3,)`` float32: the buttress law's stiffness (N/m), damping (N*s/m) and the safety distance (m).
    """
    out = jax.ShapeDtypeStruct(xw.shape, jnp.float32)
    call = jax.ffi.ffi_call(OBSTACLES_TARGET, out, vmap_method="sequential")
    f32 = jnp.float32
    return call(
        xw,
        vw,
        cells.astype(jnp.int32),
        table.astype(jnp.int32),
        centers.astype(f32),
        radii.astype(f32),
        jnp.asarray(hull_radii, f32),
        jnp.asarray(law, f32),
    )
