"""The persistent compilation cache: a second run of the same scenario skips compiling.

physplan's programs take seconds to compile (a 30 s corridor: about 3 s, a
rover on hills: 3-6 s, a tuning gradient: 10 s); JAX can keep the compiled
executables on disk and load them in a later process. :func:`enable` points
JAX's persistent cache at a folder (default :func:`default_dir`), caches
every program whatever its compile time, and caps the folder's size (JAX
evicts the least recently used entries beyond it). The CLI enables it unless
``--no-cache`` is given; ``physplan cache info`` and ``physplan cache clear``
show and empty it.

Checked on jaxlib 0.10.2 on an AVX-512 Xeon: the entries load (the corridor's
evaluator: 3.3 s cold, 0.32 s warm); a known JAX report (jax-ml/jax#38445)
has CPU entries rejected on reload on some AVX-512 machines with other
jaxlib versions, which then only costs the compile, never a wrong result.
A cached executable is the same program: its results are the same bits.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["DEFAULT_MAX_BYTES", "clear", "default_dir", "enable", "info"]

DEFAULT_MAX_BYTES = 2 * 2**30
"""The cache folder's size cap (bytes): JAX drops the least recently used entries beyond it."""


def default_dir() -> Path:
    """``$PHYSPLAN_CACHE_DIR``, else ``$XDG_CACHE_HOME/physplan/jax``, else ``~/.cache/physplan/jax``."""
    if os.environ.get("PHYSPLAN_CACHE_DIR"):
        return Path(os.environ["PHYSPLAN_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "physplan" / "jax"


def enable(folder=None, *, max_bytes=DEFAULT_MAX_BYTES) -> Path | None:
    """Cache compiled programs in ``folder`` (default :func:`default_dir`); returns it, or ``None`` if unusable.

    Call before the first program compiles (JAX fixes its cache then). An
    unwritable folder leaves the cache off: a run is never refused for it.
    """
    import jax

    folder = Path(folder) if folder is not None else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # small programs too
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", int(max_bytes))
    return folder


def info(folder=None) -> dict:
    """``{"folder", "entries", "bytes"}`` of the cache folder."""
    folder = Path(folder) if folder is not None else default_dir()
    files = [f for f in folder.glob("*") if f.is_file()] if folder.is_dir() else []
    return {"folder": str(folder), "entries": len(files), "bytes": sum(f.stat().st_size for f in files)}


def clear(folder=None) -> dict:
    """Remove the cache folder's entries; returns what was there (:func:`info`)."""
    folder = Path(folder) if folder is not None else default_dir()
    before = info(folder)
    if folder.is_dir():
        shutil.rmtree(folder)
    return before
