"""Many plans as one compiled program: a batch of keys and task parameters, sharded over devices.

:func:`plan_many` ``vmap``-s the planner's whole loop (:func:`hapticrrt_jax.plan`'s
start and growth) over a batch of plans and splits the batch over a one-axis
device mesh with ``jax.shard_map``: each device grows its block of plans in its
own loop, with no communication between devices, so a device whose plans are
done stops while the others run. After ``jax.distributed.initialize(...)``
``jax.devices()`` lists every process's devices: the same call then spans all of
them, each process holding, and returning, the plans of its own devices.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _planner
from . import _xla
from ._result import PlanResult
from ._settings import Settings
from ._task import Task

#: The mesh axis the batch of plans is split over.
AXIS = "plans"


@dataclasses.dataclass
class PlanBatch(Sequence):
    """What :func:`plan_many` returns: the plans this process holds, in batch order.

    A sequence of :class:`PlanResult` (``batch[i]``, ``len(batch)``, iteration).
    In one process it holds every plan; after ``jax.distributed.initialize``
    each process holds those of its own devices.

    ``indices (len,)``: each held plan's position in the batch (``keys[i]``,
    ``params`` lane ``i``). ``size``: plans in the whole batch, on every process.
    ``run_s``: seconds of the compiled call on this process, compilation
    excluded (each plan's own ``run_s`` is ``run_s / size``: the batch's
    amortised time per plan). ``compile_s``: seconds compiling now (0 when the
    program was compiled before in this process). ``devices``: devices the
    batch is split over (all processes). ``lanes_per_device``: plans per device,
    the batch padded up to a multiple of ``devices`` with idle lanes.
    ``iterations (len,)``: the planner iterations each held plan ran.
    ``state_bytes``: memory of one lane's loop state (the tree's
    arrays at their compiled capacity): one device holds
    ``lanes_per_device * state_bytes``.
    """

    results: list
    indices: np.ndarray
    size: int
    run_s: float
    compile_s: float
    devices: int
    lanes_per_device: int
    state_bytes: int

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, i):
        return self.results[i]

    def __iter__(self) -> Iterator[PlanResult]:
        return iter(self.results)

    @property
    def iterations(self) -> np.ndarray:
        return np.asarray([r.iterations for r in self.results], dtype=np.int64)

    def summary(self) -> dict:
        """Counts and times of the held plans (JSON-ready)."""
        return {"plans": len(self), "size": self.size, "goal_reached": int(sum(r.goal_reached for r in self)),
                "run_s": float(self.run_s), "compile_s": float(self.compile_s),
                "plans_per_s": float(self.size / self.run_s) if self.run_s > 0 else None,
                "devices": self.devices, "lanes_per_device": self.lanes_per_device,
                "state_bytes": self.state_bytes}


def _key_batch(keys) -> tuple[np.ndarray | None, object, object]:
    """``(key data (P, ...) or None for a single key, the single key or None, the keys' PRNG impl)``,
    validated."""
    if isinstance(keys, (int, np.integer)):
        k = _planner.as_key(keys)
        return None, k, jax.random.key_impl(k)
    if isinstance(keys, jax.Array) and jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        if keys.ndim == 0:
            return None, keys, jax.random.key_impl(keys)
        if keys.ndim != 1:
            raise ValueError(f"keys must be one key or a 1-D batch of keys, got shape {keys.shape}")
        return np.asarray(jax.random.key_data(keys)), None, jax.random.key_impl(keys)
    arr = np.asarray(keys)
    default = jax.random.key_impl(jax.random.key(0))
    if arr.dtype == np.uint32 and arr.ndim == 2 and arr.shape[1] == 2:   # legacy PRNGKeys (P, 2)
        return arr, None, default
    if arr.dtype.kind in "iu" and arr.shape == (0,):
        raise ValueError("keys is an empty batch")
    if arr.dtype.kind not in "iu" or arr.ndim != 1:
        raise ValueError("keys must be an int seed, a sequence of int seeds, a batch of jax.random.key(...) "
                         f"(shape (P,)) or of legacy PRNGKeys (shape (P, 2)); got {arr.dtype} of shape {arr.shape}")
    return np.stack([np.asarray(jax.random.key_data(jax.random.key(int(s)))) for s in arr]), None, default


def _params_lanes(task: Task, params) -> list | None:
    """``params``, a pytree of ``task.params``' structure with a leading batch axis, as a list of lanes."""
    if params is None:
        return None
    want = jax.tree.structure(task.params)
    got = jax.tree.structure(params)
    if got != want:
        raise ValueError(f"params must have the structure of the task's params with a leading batch axis; "
                         f"the task's is {want}, got {got}")
    base, leaves = jax.tree.leaves(task.params), [np.asarray(x) for x in jax.tree.leaves(params)]
    if not leaves:
        raise ValueError("params is an empty pytree: nothing to batch over")
    P = leaves[0].shape[0] if leaves[0].ndim else None
    for b, x in zip(base, leaves):
        if P is None or x.shape != (P,) + np.shape(b):
            raise ValueError(f"every params leaf must have shape (P,) + its shape in the task's params, with "
                             f"one P: got {x.shape} for a leaf of shape {np.shape(b)}"
                             + ("" if P is None else f" (P = {P} from the first leaf)"))
    if P < 1:
        raise ValueError("params has a batch of 0 lanes")
    return [jax.tree.unflatten(want, [x[i] for x in leaves]) for i in range(P)]


def plan_many(task: Task, keys, *, params=None, settings: Settings | None = None, max_nodes: int | None = None,
              stop_at_goal: bool = True, devices=None, batching: str | None = None, **overrides) -> PlanBatch:
    """Grow a batch of HapticRRT trees as one compiled program, split over devices.

    On one device, lane ``i`` grows exactly the tree ``plan(task.replace(params=params_i),
    key=keys[i], max_nodes=..., **settings)`` grows, bit for bit, under ``batching="map"``.

    **Arguments:**

    - ``task``: the :class:`Task`.
    - ``keys``: a sequence of int seeds, a batch of keys (``jax.random.key``
      over a ``(P,)`` array, or legacy ``(P, 2)`` uint32 PRNGKeys), or one
      seed or key shared by every lane of a ``params`` batch.
    - ``params``: ``None`` (every lane uses ``task.params``), or a pytree of
      the structure of ``task.params`` whose every leaf has a leading batch
      axis ``P`` (e.g. ``{"m": jnp.array([0.1, 0.5]), ...}`` with every other
      entry repeated). Each lane's start is checked for its own ``params``,
      and settings derived from the start (``epsilon``, the haptic threshold)
      are derived per lane. With a batch of keys too, the two ``P`` must agree.
    - ``settings``, ``max_nodes``, ``stop_at_goal``, ``**overrides``: as
      :func:`plan` (the same settings for every lane; those derived from the
      start may differ).
      Every lane must compile to the same program: a lane whose settings change
      a static setting (``batch``, ``solver``, ...) is an error.
    - ``devices``: the devices to split the batch over (default
      ``jax.devices()``: every device of every process).
    - ``batching``: how one device runs its block of plans. ``"map"``
      (``lax.map``, the default on the CPU): one plan after another inside the
      program, each taking only its own iterations, each tree bit for bit the
      one :func:`plan` grows. ``"vmap"`` (the default on other backends): one
      vectorised loop over the block, the way to fill a GPU; every iteration
      computes every lane of the block, a lane that is done early (at its goal,
      its budget, with nothing left to extend) waiting, computed and discarded,
      until the block's slowest lane is done (a block costs ``lanes_per_device``
      times its slowest lane's iterations), and the trees agree with
      :func:`plan`'s to rounding (~1e-13 on the pendulum), not bit for bit.

    **Returns:** a :class:`PlanBatch` of the plans this process holds.

    **Devices:** in one process a batch uses at most ``P`` devices. The batch
    is padded with idle lanes (a budget of one node: they stop at once) to a
    multiple of the device count, under ``"map"`` to
    blocks of a power of two (so that batch sizes share compiled programs),
    and split into equal contiguous blocks, one per device, by ``jax.shard_map`` over a one-axis
    :class:`~jax.sharding.Mesh`. Devices do not communicate: a device whose block
    is done idles until the slowest block is. XLA compiles a program split
    over several devices differently from a one-device program, so there the
    trees agree with :func:`plan`'s in every node, parent and status in the
    tests, their coordinates to rounding (up to ~1e-5 on the clip's contact
    edges), not bit for bit.
    """
    if not isinstance(task, Task):
        raise TypeError("plan_many() needs a hapticrrt_jax.Task")
    if batching is None:
        batching = "map" if jax.default_backend() == "cpu" else "vmap"
    if batching not in ("vmap", "map"):
        raise ValueError(f"batching must be 'vmap' or 'map', got {batching!r}")
    key_data, one_key, impl = _key_batch(keys)
    lanes = _params_lanes(task, params)
    if key_data is None and lanes is None:
        raise ValueError("plan_many needs a batch: a sequence of keys, or params with a batch axis")
    if key_data is not None and lanes is not None and key_data.shape[0] != len(lanes):
        raise ValueError(f"keys and params disagree on the batch size: {key_data.shape[0]} keys, "
                         f"{len(lanes)} params lanes")
    if key_data is None:
        key_data = np.stack([np.asarray(jax.random.key_data(one_key))] * len(lanes))
    P = int(key_data.shape[0])
    if P < 1:
        raise ValueError("keys is an empty batch")

    tasks = [task] if lanes is None else [task.replace(params=p) for p in lanes]
    progs = [_planner.program(t, max_nodes, stop_at_goal, settings, overrides) for t in tasks]
    for i, pr in enumerate(progs[1:], 1):
        if pr.static != progs[0].static:
            raise ValueError(f"params lane {i} compiles a different program from lane 0 (its settings change a "
                             "static setting: batch, solver, lanes, goal steering on/off, ...); split the batch")
    prog = progs[0]
    lane_of = (lambda i: 0) if lanes is None else (lambda i: i)

    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("devices is empty")
    if jax.process_count() == 1:
        # no device holds padding alone: a program split over more devices costs more to launch
        # (a pendulum plan on 2 devices took 12 ms against 4.4 ms on one)
        devs = devs[:P]
    D = len(devs)
    per = -(-P // D)
    if batching == "map":
        # blocks of a power of two: batch sizes share programs (an idle lane costs a few microseconds)
        per = 1 << (per - 1).bit_length()
    P_pad = per * D
    # padding lanes: copies of lane 0 with a budget of one node (the root): they stop at once
    pad_pp = prog.pp._replace(max_nodes=np.asarray(1, np.int32))

    def lane_args(i):
        if i >= P:
            return prog.start + (pad_pp, key_data[0], tasks[0].params)
        j = lane_of(i)
        return progs[j].start + (progs[j].pp, key_data[i], tasks[j].params)

    host = [lane_args(i) for i in range(P_pad)]
    stacked = jax.tree.map(lambda *xs: None if xs[0] is None else np.stack([np.asarray(x) for x in xs]), *host,
                           is_leaf=lambda x: x is None)
    mesh = Mesh(np.asarray(devs), (AXIS,))
    sharding = NamedSharding(mesh, PartitionSpec(AXIS))
    if jax.process_count() == 1:
        args = jax.device_put(stacked, sharding)      # one call for every leaf
    else:  # each process puts the rows of its own devices
        args = jax.tree.map(lambda a: jax.make_array_from_callback(a.shape, sharding, lambda idx, a=a: a[idx]),
                            stacked)

    def one(z0, u0, W0, logdet0, J0, pp, kd, params):
        state = prog.init_fn(z0, u0, W0, logdet0, J0, pp, jax.random.wrap_key_data(kd, impl=impl))
        state = prog.grow_fn(state, pp.max_nodes, params, pp)
        return state._replace(key=jax.random.key_data(state.key))

    if batching == "vmap":
        block = jax.vmap(one)
    else:
        def block(*a):
            return jax.lax.map(lambda x: one(*x), a)

    fn = jax.shard_map(block, mesh=mesh, in_specs=PartitionSpec(AXIS), out_specs=PartitionSpec(AXIS),
                         check_vma=False)  # the planner builds loop carries from constants (jnp.full, ...)
    static = (prog.static, tuple((d.process_index, d.id) for d in devs), str(impl), batching)
    run_c, compile_s = _xla.compiled("grow_many", static, fn, *args)
    t0 = time.perf_counter()
    out = run_c(*args)
    jax.block_until_ready(out)
    run_s = time.perf_counter() - t0

    leaves, treedef = jax.tree.flatten(out)
    # this process's lanes: the rows of its devices' shards
    rows: dict = {}
    for li, leaf in enumerate(leaves):
        for shard in leaf.addressable_shards:
            sl = shard.index[0]
            rows.setdefault(sl.start or 0, [None] * len(leaves))[li] = np.asarray(shard.data)
    state_bytes = int(sum(leaf.nbytes for leaf in leaves) // P_pad)
    results, indices = [], []
    for start in sorted(rows):
        block_leaves = rows[start]
        for r in range(block_leaves[0].shape[0]):
            i = start + r
            if i >= P:
                continue
            st = jax.tree.unflatten(treedef, [x[r] for x in block_leaves])
            st = st._replace(key=jax.random.wrap_key_data(st.key, impl=impl))
            j = lane_of(i)
            res = PlanResult.from_state(tasks[j], progs[j].settings, st, compile_s=compile_s, run_s=run_s / P,
                                        stop_at_goal=stop_at_goal, max_nodes=progs[j].max_nodes)
            res.config["batch"] = {"size": P, "index": i, "run_s": run_s, "devices": D, "lanes_per_device": per}
            results.append(res)
            indices.append(i)
    return PlanBatch(results=results, indices=np.asarray(indices, dtype=np.int64), size=P, run_s=run_s,
                     compile_s=compile_s, devices=D, lanes_per_device=per, state_bytes=state_bytes)


__all__ = ["PlanBatch", "plan_many", "AXIS"]
