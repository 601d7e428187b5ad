"""Compiling this package's programs: XLA options for the CPU, and one compiled program per key.

Every program of the package is compiled ahead of time here (``jax.jit(fn).lower(...)``,
then :func:`compile_lowered`), so that the CPU options apply to all of them and a
program is compiled once per process for a static key and argument shapes.
"""

from __future__ import annotations

import time

import jax
import numpy as np

#: XLA options for every program this package compiles for the CPU (planner, start check,
#: rollout, DMP-BBO). ``xla_cpu_use_fusion_emitters = False``: XLA:CPU's older elemental
#: emitters instead of its MLIR fusion emitters (faster to compile, runs as fast or faster
#: here). ``xla_cpu_experimental_ynn_fusion_type = ""``: no YNNPACK fusions; the tiny dots of
#: a potential's Hessian run as plain XLA dots. ``xla_cpu_multi_thread_eigen = False``: the
#: 2 x 2 to 16 x 16 dots here cost more to hand to a second thread than they save.
#: (``benchmarks/README.md`` has the measurements.) An option the installed XLA does not
#: know is dropped for the rest of the process (JAX rejects it with "No such compile
#: option"), so a newer jaxlib still compiles; set this to ``{}`` for XLA's defaults.
CPU_COMPILER_OPTIONS: dict = {"xla_cpu_use_fusion_emitters": False, "xla_cpu_experimental_ynn_fusion_type": "",
                              "xla_cpu_multi_thread_eigen": False}
_REJECTED_OPTIONS: set = set()


#: Added to :data:`CPU_COMPILER_OPTIONS` for a program compiled with ``quick=True``: LLVM's
#: optimisation off. A program evaluated a few times per task (the start check's derivative
#: kernel, a callable start guess) compiles in half the time and its microseconds of run time
#: do not matter; the planner's programs, which run for the whole plan, are optimised.
QUICK_OPTIONS: dict = {"xla_backend_optimization_level": 0}


def compile_lowered(lowered, quick: bool = False):
    """``lowered.compile()`` with :data:`CPU_COMPILER_OPTIONS` (and :data:`QUICK_OPTIONS` where
    ``quick``) on the CPU backend."""
    if jax.default_backend() != "cpu":
        return lowered.compile()
    base = {**CPU_COMPILER_OPTIONS, **QUICK_OPTIONS} if quick else CPU_COMPILER_OPTIONS
    while True:
        opts = {k: v for k, v in base.items() if k not in _REJECTED_OPTIONS}
        if not opts:
            return lowered.compile()
        try:
            return lowered.compile(compiler_options=opts)
        except Exception as e:  # jaxlib's runtime error; only an unknown option is handled
            bad = [k for k in opts if f"No such compile option: '{k}'" in str(e)]
            if not bad:
                raise
            _REJECTED_OPTIONS.update(bad)


# Compiled programs, keyed by a kind, everything static, and the shapes of the traced arguments.
_COMPILED: dict = {}
# Programs XLA is compiling in an executor (compiled(..., executor=...)), by the same keys: a
# later request for one waits for that compile instead of starting another.
_PENDING: dict = {}


def _abstract(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((tuple(np.shape(x)), str(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype))
                          for x in leaves)


def pack(tree):
    """A pytree of host (numpy) values as one flat vector per dtype: ``(layout, vectors)``.

    A compiled call costs per argument leaf (its transfer, its check against the program's
    signature): the planner's ~35 settings and start values go as three vectors instead
    (:func:`unpack` inside the program restores the tree; its static slices cost nothing
    there). ``layout`` (hashable: the tree structure, and per leaf its dtype, offset and shape)
    selects the program with the vectors' shapes; ``vectors`` is a tuple in ``layout``'s
    dtype order.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    groups: dict = {}
    spec = []
    for x in leaves:
        a = np.asarray(x)
        parts = groups.setdefault(a.dtype.str, [])
        spec.append((a.dtype.str, sum(v.size for v in parts), a.shape))
        parts.append(a.ravel())
    dtypes = tuple(sorted(groups))
    return (treedef, tuple(spec), dtypes), tuple(np.concatenate(groups[d]) for d in dtypes)


def unpack(layout, vectors):
    """The pytree :func:`pack` packed, from its ``layout`` and (device or traced) ``vectors``."""
    treedef, spec, dtypes = layout
    by = dict(zip(dtypes, vectors))
    leaves = [by[d][off:off + int(np.prod(shape, dtype=int))].reshape(shape) for d, off, shape in spec]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def compiled(kind, static, fn, *args, abstract_args=None, donate_argnums=(), quick: bool = False,
             on_lowered=None, executor=None):
    """AOT-compile ``fn`` for ``args`` once per ``(kind, static)`` and argument shapes.

    Returns ``(compiled, seconds spent compiling now)``: 0 when the program was
    compiled before in this process. ``abstract_args``, a thunk, supplies
    shape-only stand-ins for arguments not computed yet. ``donate_argnums``: as
    :func:`jax.jit`'s (the caller must not use a donated argument again; XLA
    then updates its buffers in place instead of copying them in). ``quick``: compile
    without LLVM's optimisation (:data:`QUICK_OPTIONS`), for a program run only a few times.
    ``on_lowered``: called with no arguments once the program is traced and lowered, before XLA
    compiles it (which releases the GIL: a thread started there runs beside the compile, not
    against its Python tracing); not called when the program is cached.

    ``executor`` (a :class:`concurrent.futures.Executor`): the program is traced and lowered
    here, in the caller's thread (so that thread-local JAX settings, a default device, apply),
    and XLA compiles it in the executor, beside whatever the caller does next. Returns
    ``(wait, seconds spent lowering now)``: ``wait()`` gives the compiled program once XLA is
    done (and keeps it for the process). Until then a request for the same program (with an
    executor or without) waits for that compile: without one it returns the seconds it waited.
    """
    k = (kind, static, _abstract(args), tuple(donate_argnums), quick)
    hit = _COMPILED.get(k)
    if hit is not None:
        return (lambda: hit, 0.0) if executor is not None else (hit, 0.0)
    pending = _PENDING.get(k)
    if pending is not None and pending.cancelled():   # (its executor shut down before it started)
        del _PENDING[k]
        pending = None
    if pending is not None:
        wait = _waiter(k, pending)
        if executor is not None:
            return wait, 0.0
        t = time.perf_counter()
        out = wait()
        return out, time.perf_counter() - t
    t = time.perf_counter()
    if abstract_args is not None:
        args = abstract_args()
    lowered = jax.jit(fn, donate_argnums=donate_argnums).lower(*args)
    if on_lowered is not None:
        on_lowered()
    if executor is not None:
        future = _PENDING[k] = executor.submit(compile_lowered, lowered, quick)
        return _waiter(k, future), time.perf_counter() - t
    out = compile_lowered(lowered, quick)
    dt = time.perf_counter() - t
    _COMPILED[k] = out
    return out, dt


def _waiter(k, future):
    """``wait()`` for the program compiling in ``future`` under key ``k``: its compiled program,
    kept for the process (a failed compile is forgotten: the next request compiles again)."""
    def wait():
        try:
            out = _COMPILED[k] = future.result()
        finally:
            if _PENDING.get(k) is future:
                del _PENDING[k]
        return out
    return wait
