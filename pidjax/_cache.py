"""JAX's persistent compilation cache, in the user's cache directory.

Compiling a simulation takes 20-90 s on a CPU and running it well under that,
so the second process that runs the same kind of scene (same solver, granule
count and dimension, sample count) should not compile again. JAX can keep
compiled programs on disk; `enable_compilation_cache` points it at a
directory. The `pidjax` command calls it at start-up; the Python API leaves
JAX's configuration to the user and documents the call.
"""

from __future__ import annotations

import os
from pathlib import Path

# The environment variable that sets the CLI's cache directory, or turns the
# cache off with "0", "off" or "" (empty).
CACHE_ENV = "PIDJAX_COMPILATION_CACHE"


def default_cache_dir() -> Path:
    """`$XDG_CACHE_HOME/pidjax/jax`, or `~/.cache/pidjax/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "pidjax" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep JAX's compiled programs on disk, so later processes reuse them.

    Call before the first simulation. The cache holds one entry per compiled
    program (a few MB each); delete the directory to clear it. Entries are
    keyed by the program, the JAX version and the device, so a stale entry is
    never used.

    Args:
        path: the cache directory. None: `$PIDJAX_COMPILATION_CACHE` if set
            (where "0", "off" or "" turns the cache off), else
            `default_cache_dir()`.

    Returns:
        The directory in use, or None if the cache is off or the directory
        cannot be created (then JAX compiles as usual, without caching).

    Example:
        >>> import pidjax
        >>> pidjax.enable_compilation_cache("/tmp/pidjax-cache")  # doctest: +SKIP
        PosixPath('/tmp/pidjax-cache')
    """
    import jax

    if path is None:
        env = os.environ.get(CACHE_ENV)
        if env is not None and env.strip().lower() in ("", "0", "off"):
            return None
        path = env or default_cache_dir()
    path = Path(path).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every simulation compiles for seconds; what compiles faster than this is
    # not worth a disk read.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
