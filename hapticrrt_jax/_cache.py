"""JAX's persistent compilation cache: compiled planners reused by later processes.

A planner program is compiled once per task, capacity rung (``_planner.tree_capacity``:
budgets of up to 1024 nodes share one, then 1536, 2048, 3072, ...) and batch (seconds on a
2-core CPU: ``benchmarks/compile_time.py``). With the cache on, a later process that plans on the same task
loads the compiled program from disk instead: it still traces and lowers the
program (the cache key is a hash of it), but skips XLA's compilation. Every
program of this package is cacheable: none holds a host callback (tested).

The ``hapticrrt`` command turns the cache on by default; a script or notebook
calls :func:`enable_compilation_cache` first.
"""

from __future__ import annotations

import os

import jax
from jax.experimental.compilation_cache import compilation_cache as _jax_cache

#: Environment variable naming the cache folder (overrides the default).
CACHE_ENV = "HAPTICRRT_CACHE_DIR"


def default_cache_dir() -> str:
    """``$HAPTICRRT_CACHE_DIR``, else ``$XDG_CACHE_HOME/hapticrrt_jax/xla`` (``~/.cache/...``)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hapticrrt_jax", "xla")


def compilation_cache_dir() -> str | None:
    """The folder JAX's persistent compilation cache uses now (``None``: off)."""
    return jax.config.jax_compilation_cache_dir or None


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str:
    """Turn on JAX's persistent compilation cache; returns the folder in use.

    ``path``: the folder. Without one, a folder already configured for JAX
    (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is kept, else
    :func:`default_cache_dir`. The folder is created readable by its owner
    only: JAX runs what it loads from there, so it must not be writable by
    anyone you do not trust (JAX's own warning). Programs that compile in
    under ``jax_persistent_cache_min_compile_time_secs`` (1 s by default) are
    not stored. Call it before the first compilation, or programs compiled
    earlier in the process are not stored; calling it again with another
    folder switches to that folder.
    """
    if path is None:
        current = compilation_cache_dir()
        path = current if current and not os.environ.get(CACHE_ENV) else default_cache_dir()
    path = os.path.abspath(os.path.expanduser(os.fspath(path)))
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"compilation cache path {path!r} exists and is not a folder")
    os.makedirs(path, mode=0o700, exist_ok=True)
    if compilation_cache_dir() != path:
        jax.config.update("jax_compilation_cache_dir", path)
        # JAX decides once per process, at the first compilation, whether a cache is in use
        _jax_cache.reset_cache()
    return path


def disable_compilation_cache() -> None:
    """Turn JAX's persistent compilation cache off for this process (the files stay)."""
    if compilation_cache_dir() is not None:
        jax.config.update("jax_compilation_cache_dir", None)
        _jax_cache.reset_cache()
