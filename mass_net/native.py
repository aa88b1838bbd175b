"""Native CPU kernels behind ``jax.ffi``: the rigid terrain contact of rolling wheels, written for the machine.

:class:`~mass_net.contacts.TerrainContact` built with ``native=True`` runs its
exact law for towed rolling wheels through the XLA FFI custom call of
``mass_net/kernels/contact.cc`` instead of its XLA program, where it can (see
:func:`supports`); the XLA path stays the reference that the tests compare
the kernel with, and the path every other case, accelerators included, runs.
:class:`~mass_net.soil_contact.SoilContact` built with ``native=True`` runs
its exact column law on cylindrical wheels through the kernel of
``mass_net/kernels/soil.cc`` (:func:`soil_columns`; its per-ball sinkage
updated in place), built into the same library.

The kernel does what :meth:`~mass_net.contacts.TerrainContact.pair_terms`
and the rolling law do: each wheel's cell row of candidates, the overlap of
every candidate, the ``nearest`` deepest (the order of
:func:`~mass_net.contacts.largest`), the exact rolling law on them, summed in
that order, with the overflow test. Each rollout is computed alone, 16
rollouts to a vector, the last block padded: a rollout's result does not
depend on its batch (bitwise). It differs from the XLA path by rounding only
(XLA contracts multiply-adds into FMAs, the kernel is compiled without:
``-ffp-contract=off``), about 1e-6 of the positions after 100 steps of rover6
on hills.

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
    "SOIL_TARGET",
    "SOURCE",
    "SOURCES",
    "TARGET",
    "available",
    "export",
    "library_path",
    "reason",
    "rolling_contact",
    "soil_columns",
]

SOURCE = Path(__file__).resolve().parent / "kernels" / "contact.cc"
HEADERS = (SOURCE.parent / "rolling_law.h",)  # the wheel law, shared with benchmarks/limit/rover_step.c
TARGET = "physplan_rolling_contact"
#: The sources built into the one library, and the FFI targets it registers: ``(target, symbol)``.
SOURCES = (SOURCE, SOURCE.parent / "soil.cc")
SOIL_TARGET = "physplan_soil_columns"
TARGETS = ((TARGET, "PhysplanRollingContact"), (SOIL_TARGET, "PhysplanSoilColumns"))
#: The kernel's compiler flags. ``-fno-math-errno -fno-trapping-math`` let the compiler vectorise the law's
#: ``sqrt`` and divisions (with them, GCC 12 left its loop scalar: the kernel was 2x slower than XLA's program);
#: ``-ffp-contract=off`` keeps every product rounded as the source writes it.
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


def library_path(compiler: str) -> Path:
    """Where the library built by ``compiler`` lives: named by a digest of the source, flags, compiler, jaxlib."""
    import jaxlib

    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    digest = hashlib.sha256()
    sources = [*(s.read_bytes() for s in SOURCES), *(h.read_bytes() for h in HEADERS)]
    for part in (*sources, " ".join(FLAGS).encode(), version.encode(), jaxlib.__version__.encode()):
        digest.update(part)
    folder = Path(os.environ.get("PHYSPLAN_NATIVE_DIR") or Path.home() / ".cache" / "physplan" / "native")
    return folder / f"contact-{digest.hexdigest()[:16]}.so"


def _build(compiler: str, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        cmd = [compiler, *FLAGS, f"-I{jax.ffi.include_dir()}", *map(str, SOURCES), "-o", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            names = ", ".join(s.name for s in SOURCES)
            raise RuntimeError(f"{Path(compiler).name} failed on {names}: {done.stderr.strip()[-400:]}")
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
        path = library_path(compiler)
        if not path.is_file():
            _build(compiler, path)
        library = ctypes.cdll.LoadLibrary(str(path))
        for target, symbol in TARGETS:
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
    checks = [jax.export.DisabledSafetyCheck.custom_call(target) for target, _ in TARGETS]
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
      law: ``stiffness``, ``damping``, ``friction``, ``rolling_resistance``, ``slip_velocity`` (numbers).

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
        nearest=np.int32(nearest),
        stiffness=np.float32(law["stiffness"]),
        damping=np.float32(law["damping"]),
        friction=np.float32(law["friction"]),
        rolling=np.float32(law["rolling_resistance"]),
        slip_velocity=np.float32(law["slip_velocity"]),
    )


def soil_columns(
    xw, vw, axle, cells, rows, sinkage, radii, bands, moduli, *, soil, area, cell_width, layer, min_normal_z, far
):
    """The column law of :class:`~mass_net.soil_contact.SoilContact` on cylindrical wheels, by the native kernel.

    Args:
      xw, vw: ``(3, n_wheels, *batch)`` float32 positions and velocities of the wheels (kernel layout).
      axle: ``(3, n_wheels, *batch)`` each wheel's unit axle vector.
      cells: ``(n_wheels, *batch)`` int32, each wheel's cell (the grid's outside row where off the grid).
      rows: ``(n_cells + 1, 4, capacity)`` float32, :meth:`~mass_net.soil_contact.SoilContact.rows`.
      sinkage: ``(*batch, n_balls + 1)`` float32, the permanent sinkage per terrain ball (rollout-major).
      radii, bands, moduli: ``(n_wheels,)`` float32: ``R``, ``b / 2 + h`` (the band a column's share counts
        in: the wheel's half width and the column's) and ``k_c / b + k_phi``.
      soil: the :class:`~mass_net.soil.Soil` (its ``n``, ``elastic_modulus``, ``damping``).
      area, cell_width, layer: the column's area (m^2), its width ``2 h`` (m) and the layer's depth (m).
      min_normal_z, far: :data:`~mass_net.soil_contact.MIN_NORMAL_Z` and the grid's ``FAR`` (m).

    Returns ``(force (3, n_wheels, *batch), load, area, sunk (n_wheels, *batch), sinkage)``: the force on each
    wheel, its vertical load (N), touched area (m^2) and deepest total sinkage under it (m, ``-far`` where
    none), as the XLA law's, and the permanent sinkage after the step (the input's buffer, updated in place
    where the columns press: see ``mass_net/kernels/soil.cc``).
    """
    wheel = xw.shape[1:]
    out = (
        jax.ShapeDtypeStruct(xw.shape, jnp.float32),
        jax.ShapeDtypeStruct(wheel, jnp.float32),
        jax.ShapeDtypeStruct(wheel, jnp.float32),
        jax.ShapeDtypeStruct(wheel, jnp.float32),
        jax.ShapeDtypeStruct(sinkage.shape, jnp.float32),
    )
    call = jax.ffi.ffi_call(SOIL_TARGET, out, vmap_method="sequential", input_output_aliases={5: 4})
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return call(
        xw,
        vw,
        axle,
        cells.astype(jnp.int32),
        rows,
        sinkage,
        f32(radii),
        f32(bands),
        f32(moduli),
        n=np.float32(soil.n),
        elastic_modulus=np.float32(soil.elastic_modulus),
        damping=np.float32(soil.damping),
        column_area=np.float32(area),
        cell_width=np.float32(cell_width),
        layer=np.float32(layer),
        min_normal_z=np.float32(min_normal_z),
        far=np.float32(far),
    )
