"""Batch benchmark: several planners on the same tasks, seeds and masses, judged the same way.

Every run's control path is executed by :func:`hapticrrt_jax.execute` under
the task's potential (with the run's mass): ``goal_reached`` is that
executed outcome for every method, HapticRRT's own paths included (its
tree's claim is kept as ``planned_goal``). ``haptic_distance`` is the
executed path's pure haptic distance. Times: ``run_s`` is each method's
time to its own final answer with compilation excluded (``compile_s``
apart; AtlasRRT's chart setup is ``setup_s``).

Results are appended to a JSON Lines file one object per run as it
finishes (flushed and synced), so an interrupted benchmark loses nothing, and
``resume=True`` skips the runs already in the file (a torn last line, from a
kill mid-write, is cut off and its run repeated; any other unreadable line is
an error). The file is locked (``flock``) for the whole run: a second bench
on it is refused.

Command line: ``hapticrrt bench --tasks pendulum_impedance --methods hapticrrt,atlas-rrt
--masses 0.1,0.5 --seeds 10 --json out.jsonl [--resume] [--plot out.png]``
(also ``python benchmarks/bench.py ...``).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import time
from typing import Callable

import numpy as np

#: The paper's numbers, printed beside the measured table for reference.
PAPER = {
    ("pendulum", "atlas-rrt"): "Table I: 4/5 (0.1 kg), 0/5 (0.5 kg), 0.076 s",
    ("pendulum", "hapticrrt"): "Table I: 5/5 (0.1 kg), 5/5 (0.5 kg), 0.305 s",
    ("clip", "hapticrrt"): "Table IV: 2.74 s, haptic distance 27.23",
    ("clip", "dmp-bbo"): "Table IV: 16.14 s, haptic distance 23.92",
    ("book", "hapticrrt"): "Table VI: 48.71 s, haptic distance 35.78",
    ("book", "dmp-bbo"): "Table VI: 791.22 s, haptic distance 22.06",
}

RECORD_FIELDS = ("task", "variant", "method", "seed", "mass", "goal_reached", "planned_goal", "run_s",
                 "compile_s", "haptic_distance", "final_error", "nodes", "rollouts")


def _paper_key(task_name: str) -> str:
    return "pendulum" if task_name.startswith("pendulum") else task_name.split("-")[0]


def _paper_method(method: str) -> str:
    """The paper's method a row is shown beside: every DMP-BBO variant beside DMP-BBO, HapticRRT's beside it."""
    for base in ("dmp-bbo", "hapticrrt"):
        if method.startswith(base):
            return base
    return method


def load_spec(spec: str):
    """``name`` or ``name:variant`` -> (task, name, variant)."""
    from . import load_task

    name, _, variant = spec.partition(":")
    return load_task(name, variant or None), name, (variant or None)


# ----------------------------------------------------------------------------
# Methods: each maps (task, seed, options) to the fields of one record.
# ----------------------------------------------------------------------------


def _executed(task, answer) -> dict:
    """Execute an answer's controls on ``task`` and judge them: ``answer`` any planner's or baseline's
    result, a :class:`~hapticrrt_jax.Trajectory`, an ``(M, K)`` control path, or None (no answer)."""
    from . import execute
    from ._trajectory import as_trajectory

    u = None if answer is None else (np.asarray(answer) if isinstance(answer, np.ndarray)
                                     else as_trajectory(answer).control_path)
    if u is None or len(u) == 0:
        return {"goal_reached": False, "haptic_distance": None, "final_error": None}
    ex = execute(task, u)
    return {"goal_reached": bool(ex.goal_reached), "haptic_distance": float(ex.haptic_distance),
            "final_error": None if not math.isfinite(ex.final_error) else float(ex.final_error)}


def _planned(task, seed: int, budget: int, **settings):
    """One HapticRRT plan and the fields of its record that do not depend on how its path is judged."""
    import jax

    from . import plan

    r = plan(task, key=jax.random.key(int(seed)), max_nodes=budget, **settings)
    return r, {"planned_goal": bool(r.goal_reached), "run_s": float(r.run_s), "compile_s": float(r.compile_s),
               "nodes": int(r.n), "rollouts": None}


def run_hapticrrt(task, seed: int, *, budget: int = 5000, **_) -> dict:
    r, out = _planned(task, seed, budget)
    out.update(_executed(task, r if r.goal_reached else None))
    return out


def run_hapticrrt_paper(task, seed: int, *, budget: int = 5000, **_) -> dict:
    """HapticRRT as the paper has it: no goal steering (``goal_steer = 0``), the task's other settings."""
    r, out = _planned(task, seed, budget, goal_steer=0.0)
    out.update(_executed(task, r if r.goal_reached else None))
    return out


def run_hapticrrt_shortcut(task, seed: int, *, budget: int = 5000, **_) -> dict:
    """HapticRRT, then :func:`hapticrrt_jax.shortcut` on its path (its defaults: segments halved, 64 tries, 64 moves).

    ``run_s`` and ``compile_s`` are the plan's plus the shortcut's (the
    shortcut's time is part of this method's time to its answer);
    ``haptic_distance`` is the shortened path's, executed like every method's;
    ``planned_haptic_distance`` the plan's own path's, executed.
    """
    from . import shortcut

    r, out = _planned(task, seed, budget)
    if not r.goal_reached:
        out.update(_executed(task, None))
        return out
    try:
        s = shortcut(task, r.control_path, seed=int(seed))
    except ValueError:                     # the plan's path does not pass the goal test when executed
        out.update(_executed(task, r.control_path))
        return out
    out.update(run_s=float(r.run_s + s.run_s), compile_s=float(r.compile_s + s.compile_s),
               shortcut_s=float(s.run_s), shortcut_tries=int(s.tries), shortcut_accepted=int(s.accepted),
               shortcut_moved=int(s.moved),
               planned_haptic_distance=float(s.haptic_distance_before))
    out.update(_executed(task, s))
    return out


def run_hapticrrt_opt(task, seed: int, *, budget: int = 5000, **_) -> dict:
    """HapticRRT, then :func:`hapticrrt_jax.refine` on its path (its defaults), timed end to end.

    ``run_s`` and ``compile_s`` are the plan's plus the refinement's;
    ``haptic_distance`` is the refined path's, executed like every method's;
    ``planned_haptic_distance`` the plan's path's, split (or resampled) to
    the refinement's knots and executed (where the refinement starts).
    """
    import concurrent.futures

    from . import refine
    from ._refine import compile_ahead

    r, out = _planned(task, seed, budget)
    if not r.goal_reached:
        out.update(_executed(task, None))
        return out
    # the refinement's programs compiled before its clock starts (where this process has not yet):
    # refine's own overlap of its compile with its first executions would count their slowdown
    # (two compiles and the executions on two cores) as run time
    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        compile_ahead(task, executor=pool)
    ahead_s = time.perf_counter() - t
    try:
        f = refine(task, r)
    except ValueError:                     # the plan's path does not pass the goal test when executed
        out.update(_executed(task, r.control_path))
        return out
    out.update(run_s=float(r.run_s + f.run_s), compile_s=float(r.compile_s + ahead_s + f.compile_s),
               refine_s=float(f.run_s), refine_steps=int(f.steps), refine_rounds=int(f.rounds),
               refine_kept=int(f.kept), planned_haptic_distance=float(f.haptic_distance_before))
    out.update(_executed(task, f))
    return out


def run_atlas(task, seed: int, *, atlas_time: float = 10.0, **_) -> dict:
    from .baselines import atlas

    r = atlas.plan(task, seed=int(seed), time_limit=atlas_time)
    out = {"planned_goal": bool(r.solved), "run_s": float(r.plan_s), "compile_s": 0.0,
           "setup_s": float(r.setup_s), "nodes": int(len(r.theta_path)), "rollouts": None,
           "max_violation": None if not math.isfinite(r.max_violation) else float(r.max_violation)}
    out.update(_executed(task, r if r.solved else None))
    return out


def dmp_options(dmp_sigma) -> dict:
    """DMP-BBO's keywords for an exploration ``sigma`` (box widths; ``None``: the task's or the default)."""
    return {} if dmp_sigma is None else {"sigma": float(dmp_sigma)}


def run_dmp_bbo(task, seed: int, *, demo=None, dmp_sigma=None, **_) -> dict:
    from .baselines import dmp_bbo

    r = dmp_bbo.optimize(task, key=int(seed), demo=demo, **dmp_options(dmp_sigma))
    out = {"planned_goal": bool(r.goal_reached), "run_s": float(r.run_s), "compile_s": float(r.compile_s),
           "nodes": None, "rollouts": int(r.rollouts), "updates": int(r.updates)}
    out.update(_executed(task, r.control_path))
    return out


def run_dmp_bbo_demo(task, seed: int, *, demo=None, dmp_sigma=None, **_) -> dict:
    """DMP-BBO from a DMP fitted to a demonstrated control path (``demos`` of :func:`run`, ``--dmp-demo``)."""
    if demo is None:
        raise ValueError("dmp-bbo-demo needs a demonstration for this task")
    return run_dmp_bbo(task, seed, demo=demo, dmp_sigma=dmp_sigma)


def run_dmp_bbo_demo_batched(task, seeds, *, demo=None, dmp_sigma=None, **_) -> list[dict]:
    """:func:`run_dmp_bbo_batched` from a DMP fitted to a demonstration (as :func:`run_dmp_bbo_demo`)."""
    if demo is None:
        raise ValueError("dmp-bbo-demo-batched needs a demonstration for this task")
    return run_dmp_bbo_batched(task, seeds, demo=demo, dmp_sigma=dmp_sigma)


def load_demo(path: str) -> np.ndarray:
    """A demonstrated control path ``(M, K)`` from ``.npy`` or a text file (commas or blanks, ``#`` comments)."""
    if path.endswith(".npy"):
        demo = np.load(path)
    else:
        with open(path) as fh:
            text = fh.read().replace(",", " ")
        demo = np.loadtxt(text.splitlines(), ndmin=2)
    return np.asarray(demo, dtype=np.float64)


def run_dmp_bbo_batched(task, seeds, *, demo=None, dmp_sigma=None, **_) -> list[dict]:
    """DMP-BBO for all ``seeds`` as one compiled batch (``vmap`` over keys): one record per seed.

    ``run_s`` is the batch's run time divided by its size (the amortised
    time per seed, what batched throughput means); ``batch_run_s`` the
    batch's total and ``batch`` its size, so per-seed and batched
    throughput can be compared row by row with ``dmp-bbo``.
    """
    from .baselines import dmp_bbo

    rs = dmp_bbo.optimize_batch(task, keys=[int(s) for s in seeds], demo=demo, **dmp_options(dmp_sigma))
    out = []
    for r in rs:
        rec = {"planned_goal": bool(r.goal_reached), "run_s": float(r.run_s), "compile_s": float(r.compile_s),
               "nodes": None, "rollouts": int(r.rollouts), "updates": int(r.updates),
               "batch": int(r.config["batch"]), "batch_run_s": float(r.config["batch_run_s"])}
        rec.update(_executed(task, r))
        out.append(rec)
    return out


def run_hapticrrt_batched(task, seeds, *, budget: int = 5000, **_) -> list:
    """HapticRRT for all ``seeds`` as one :func:`hapticrrt_jax.plan_many` over every device: one record per seed.

    Each seed's tree is the one ``hapticrrt`` grows. ``run_s`` is the batch's run
    time divided by its size (the amortised time per seed); ``batch_run_s`` the
    batch's total, ``batch`` its size, ``devices`` the devices it was split over.
    After ``jax.distributed.initialize`` every process takes part, and the
    entries of the seeds another process holds are None (that process records them).
    """
    from . import plan_many

    b = plan_many(task, [int(s) for s in seeds], max_nodes=budget)
    out: list = [None] * len(seeds)
    for i, r in zip(b.indices, b):
        rec = {"planned_goal": bool(r.goal_reached), "run_s": float(r.run_s), "compile_s": float(b.compile_s),
               "nodes": int(r.n), "rollouts": None, "batch": int(b.size), "batch_run_s": float(b.run_s),
               "devices": int(b.devices)}
        rec.update(_executed(task, r if r.goal_reached else None))
        out[int(i)] = rec
    return out


METHODS: dict[str, Callable] = {"hapticrrt": run_hapticrrt, "hapticrrt-batched": run_hapticrrt_batched, "hapticrrt-paper": run_hapticrrt_paper,
                                "hapticrrt-shortcut": run_hapticrrt_shortcut, "hapticrrt-opt": run_hapticrrt_opt,
                                "atlas-rrt": run_atlas, "dmp-bbo": run_dmp_bbo,
                                "dmp-bbo-batched": run_dmp_bbo_batched, "dmp-bbo-demo": run_dmp_bbo_demo,
                                "dmp-bbo-demo-batched": run_dmp_bbo_demo_batched}
#: Methods that need a demonstration per task (``demos``).
NEEDS_DEMO = {"dmp-bbo-demo", "dmp-bbo-demo-batched"}
#: Methods that run all seeds of a (task, mass) as one batch: they take a list of seeds, return a list.
BATCHED = {"dmp-bbo-batched", "dmp-bbo-demo-batched", "hapticrrt-batched"}
#: Batched methods whose one call spans every process's devices (every process runs it, each records
#: the seeds it holds); every other job runs on one process.
COLLECTIVE = {"hapticrrt-batched"}


# ----------------------------------------------------------------------------
# The batch
# ----------------------------------------------------------------------------


def _key(rec) -> tuple:
    mass = rec.get("mass")
    return (rec["task"], rec.get("variant"), rec["method"], int(rec["seed"]),
            None if mass is None else round(float(mass), 12))


def _scan_jsonl(path) -> tuple[list[dict], int]:
    """The records of a JSON Lines file and the byte length of its complete part.

    A write interrupted by a kill leaves at most one torn line, the last one,
    without its newline: it is left out (and the length ends before it). Any
    other line that is not one JSON object is an error naming the file and
    the line: a file written by something else, or damaged.
    """
    out: list = []
    good = 0
    with open(path, "rb") as fh:
        data = fh.read()
    lines = data.split(b"\n")
    for i, raw in enumerate(lines):
        last = i == len(lines) - 1   # the text after the last newline (empty for a whole file)
        if not raw.strip():
            if not last:
                good += len(raw) + 1
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
            if not isinstance(rec, dict):
                raise ValueError("not a JSON object")
        except (UnicodeDecodeError, ValueError) as exc:
            if last:
                break   # a torn last record: the run it belongs to is not done
            raise ValueError(f"{path}, line {i + 1}: not a benchmark record ({exc}); only a torn last "
                             "line is skipped") from None
        if last:
            break       # a whole record without its newline is torn too (its write did not finish)
        out.append(rec)
        good += len(raw) + 1
    return out, good


def read_jsonl(path) -> list[dict]:
    """The records of a JSON Lines file (:func:`_scan_jsonl`: a torn last line is left out, any other
    unreadable line raises ``ValueError`` naming the file and line)."""
    if path is None or not os.path.exists(path):
        return []
    return _scan_jsonl(path)[0]


def _lock(fh, path) -> None:
    """An exclusive lock on the open records file for the whole run: a second bench on the same file is
    refused (two appending processes would interleave records and resume each other's runs)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        return
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise RuntimeError(f"{path} is being written by another hapticrrt bench (locked); wait for it, "
                           "or choose another file") from None


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """``jax.distributed.initialize`` for a benchmark over several processes, arguments checked first.

    ``coordinator``: ``host:port`` of process 0's coordination service (every
    process gives the same); ``num_processes`` >= 1; ``process_id`` in
    ``[0, num_processes)``. Must run before anything else uses JAX.
    """
    import jax

    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"coordinator must be HOST:PORT, got {coordinator!r}")
    if int(num_processes) < 1:
        raise ValueError(f"num_processes must be at least 1, got {num_processes}")
    if not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"process_id must be in [0, {int(num_processes)}), got {process_id}")
    jax.distributed.initialize(coordinator_address=str(coordinator), num_processes=int(num_processes),
                               process_id=int(process_id))


def part_path(json_path: str, process_id: int) -> str:
    """The records file process ``process_id`` of a multi-process benchmark appends to."""
    return f"{json_path}.part{int(process_id)}"


def _part_files(json_path: str) -> list[str]:
    import glob

    return sorted(p for p in glob.glob(glob.escape(json_path) + ".part*") if p[len(json_path) + 5:].isdigit())


def _processes() -> tuple[int, int]:
    """``(this process's index, number of processes)``: (0, 1) unless ``jax.distributed`` is initialised."""
    import jax

    return jax.process_index(), jax.process_count()


def _barrier(name: str, n_proc: int) -> None:
    if n_proc > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def run(tasks, methods, seeds, *, masses=None, json_path=None, resume: bool = False, progress=None,
        budget: int = 5000, atlas_time: float = 10.0, demos=None, dmp_sigma=None) -> list[dict]:
    """Run every (task, mass, method, seed); returns all records (those resumed from the file too).

    ``tasks``: specs ``name[:variant]``; ``methods``: names in :data:`METHODS`;
    ``seeds``: an int (0..seeds-1) or a list; ``masses``: None or values of
    the task parameter ``m`` (kg); ``demos``: ``{spec: path or (M, K)
    array}``, the demonstrated control paths ``dmp-bbo-demo`` starts from
    (each record keeps the path, or ``"array"``, as ``demo``); ``dmp_sigma``:
    the DMP-BBO methods' exploration ``sigma`` (None: :func:`dmp_bbo.optimize`'s
    default; every DMP-BBO record keeps it as ``dmp_sigma``). A method that
    raises becomes a record with ``error`` set and ``goal_reached`` false.

    Several processes (after :func:`init_distributed`, every process calling
    ``run`` with the same arguments): the jobs are dealt out round-robin, a
    :data:`COLLECTIVE` method's job runs on every process at once (each records
    the seeds its devices hold). Process ``i`` appends to its own file,
    :func:`part_path` (``JSON.part<i>``, locked), so no two processes write one
    file; at the end process 0 appends every part's records to ``json_path``
    and deletes the parts. ``resume`` reads ``json_path`` and every part left by
    an interrupted run (any number of processes), so it works across them.
    Returns this process's records (process 0: all of them, merged).
    """
    if dmp_sigma is not None and not (float(dmp_sigma) > 0 and math.isfinite(float(dmp_sigma))):
        raise ValueError(f"dmp_sigma must be positive and finite, got {dmp_sigma}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; known: {sorted(METHODS)}")
    demos = dict(demos or {})
    stray = sorted(set(demos) - set(tasks))
    if stray:
        raise ValueError(f"demonstrations for tasks not benchmarked: {stray}")
    if any(m in NEEDS_DEMO for m in methods):
        missing = [t for t in tasks if t not in demos]
        if missing:
            raise ValueError(f"{sorted(NEEDS_DEMO & set(methods))} need a demonstration for every task; "
                             f"none for {missing} (--dmp-demo TASK=FILE)")
    demo_label = {t: (d if isinstance(d, str) else "array") for t, d in demos.items()}
    demos = {t: (load_demo(d) if isinstance(d, str) else np.asarray(d, dtype=np.float64))
             for t, d in demos.items()}
    pid, n_proc = _processes()
    if json_path is not None and not resume:
        there = [p for p in [json_path] + _part_files(json_path) if os.path.exists(p)]
        if there:
            raise FileExistsError(f"{there[0]} exists: pass resume=True (--resume) to continue it, "
                                  "or choose another file")
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    loaded = [load_spec(t) for t in tasks]
    if masses:
        for task, name, _ in loaded:
            if "m" not in (task.params or {}):
                raise ValueError(f"--masses needs a task with a mass parameter 'm'; {name!r} has none")
    own = None if json_path is None else (json_path if n_proc == 1 else part_path(json_path, pid))
    fh = None
    if own is not None:
        fh = open(own, "a+b")
        _lock(fh, own)
    try:
        old: list = []
        if resume:
            old, good = _scan_jsonl(own)
            if good < os.path.getsize(own):
                fh.truncate(good)   # the torn last record goes; its run is run again
            for other in ([json_path] if n_proc > 1 and os.path.exists(json_path) else []) + [
                    p for p in _part_files(json_path) if p != own]:
                old += _scan_jsonl(other)[0]
        # every process must see the same finished runs before any writes: the collective jobs'
        # seed lists must agree
        _barrier("hapticrrt-bench-start", n_proc)
        records = _run_jobs(loaded, tasks, methods, seeds, masses, old, fh, progress, budget, atlas_time, demos,
                            demo_label, dmp_sigma, pid, n_proc)
    finally:
        if fh is not None:
            fh.close()   # and unlocked
    if json_path is not None:
        _barrier("hapticrrt-bench-done", n_proc)
        # (one process: the parts an interrupted multi-process run left, read above as done)
        if pid == 0 and _part_files(json_path):
            records = _merge_parts(json_path)
    return records


def _merge_parts(json_path: str) -> list[dict]:
    """Append every part file's complete records to ``json_path`` (locked), delete the parts; all records."""
    with open(json_path, "a+b") as out:
        _lock(out, json_path)
        recs, good = _scan_jsonl(json_path)
        out.truncate(good)
        for part in _part_files(json_path):
            more = _scan_jsonl(part)[0]
            for rec in more:
                out.write((json.dumps(rec) + "\n").encode("utf-8"))
            out.flush()
            os.fsync(out.fileno())
            recs += more
            os.unlink(part)
    return recs


def _run_jobs(loaded, tasks, methods, seeds, masses, old, fh, progress, budget, atlas_time, demos, demo_label,
              dmp_sigma, pid: int = 0, n_proc: int = 1) -> list[dict]:
    done = {_key(r) for r in old}
    jobs = []
    for spec, (task, name, variant) in zip(tasks, loaded):
        for mass in (masses or [None]):
            t = task if mass is None else task.with_params(m=float(mass))
            for method in methods:
                for seed in seeds:
                    rec_key = (name, variant, method, int(seed), None if mass is None else round(float(mass), 12))
                    if rec_key not in done:
                        jobs.append((t, spec, name, variant, mass, method, int(seed)))
    # a batched method's seeds of one (task, mass) become one job
    grouped: list = []
    for job in jobs:
        t, spec, name, variant, mass, method, seed = job
        if method in BATCHED and grouped and grouped[-1][5] == method and grouped[-1][0] is t:
            grouped[-1][6].append(seed)
        else:
            grouped.append([t, spec, name, variant, mass, method, [seed] if method in BATCHED else seed])
    # deal the jobs out: a collective job to every process, each other job to one, round-robin
    mine, k = [], 0
    for g in grouped:
        if g[5] in COLLECTIVE or n_proc == 1:
            mine.append(g)
        else:
            if k % n_proc == pid:
                mine.append(g)
            k += 1
    n_jobs = sum(len(g[6]) if g[5] in BATCHED else 1 for g in mine)
    records = list(old)
    n_done = 0
    for t, spec, name, variant, mass, method, seed in mine:
        seeds_here = seed if method in BATCHED else [seed]
        uses_demo = method in NEEDS_DEMO
        base = [{"task": name, "variant": variant, "method": method, "seed": sd,
                 "mass": None if mass is None else float(mass)} for sd in seeds_here]
        if uses_demo:
            for rec in base:
                rec["demo"] = demo_label[spec]
        if method.startswith("dmp-bbo"):
            for rec in base:
                rec["dmp_sigma"] = None if dmp_sigma is None else float(dmp_sigma)
        kw = dict(budget=budget, atlas_time=atlas_time, demo=demos.get(spec) if uses_demo else None,
                  dmp_sigma=dmp_sigma)
        t0 = time.perf_counter()
        try:
            if method in BATCHED:
                results = METHODS[method](t, seeds_here, **kw)
            else:
                results = [METHODS[method](t, seed, **kw)]
        except Exception as exc:  # noqa: BLE001 - a failed run is a record, not a crash
            # a collective job failed on every process alike: process 0 records it
            results = [None if method in COLLECTIVE and pid != 0 else {"goal_reached": False, "planned_goal": False, "run_s": None, "compile_s": None,
                        "haptic_distance": None, "final_error": None, "nodes": None, "rollouts": None,
                        "error": f"{type(exc).__name__}: {exc}"} for _ in seeds_here]
        wall = (time.perf_counter() - t0) / len(seeds_here)
        for rec, res in zip(base, results):
            n_done += 1
            if res is None:   # a seed another process holds (and records)
                continue
            rec.update(res)
            rec["wall_s"] = wall
            records.append(rec)
            if fh is not None:
                # one write per record, flushed and synced: a kill leaves at most a torn last line
                fh.write((json.dumps(rec) + "\n").encode("utf-8"))
                fh.flush()
                os.fsync(fh.fileno())
            if progress is not None:
                progress(n_done, n_jobs)
    return records


# ----------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------


def _med(values) -> str:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "-"
    return f"{statistics.median(v):.4g} ({min(v):.3g}-{max(v):.3g})"


def summarize(records) -> list[dict]:
    """One row per (task, variant, mass, method): successes, medians (min-max) over the successful runs."""
    groups: dict = {}
    for r in records:
        groups.setdefault((r["task"], r.get("variant"), r.get("mass"), r["method"]), []).append(r)
    rows = []
    for (task, variant, mass, method), rs in sorted(groups.items(), key=lambda kv: tuple(map(str, kv[0]))):
        ok = [r for r in rs if r.get("goal_reached")]
        rows.append({
            "task": task, "variant": variant, "mass": mass, "method": method,
            "success": f"{len(ok)}/{len(rs)}",
            "planned": f"{sum(bool(r.get('planned_goal')) for r in rs)}/{len(rs)}",
            "run_s": _med([r.get("run_s") for r in ok]),
            "run_s_all": _med([r.get("run_s") for r in rs]),
            "compile_s": _med([r.get("compile_s") for r in rs if r.get("compile_s")]),
            "final_error": _med([r.get("final_error") for r in rs]),
            "haptic_distance": _med([r.get("haptic_distance") for r in ok]),
            "nodes": _med([r.get("nodes") for r in ok]),
            "rollouts": _med([r.get("rollouts") for r in ok]),
            "paper": PAPER.get((_paper_key(task), _paper_method(method)), ""),
        })
    return rows


def format_table(rows) -> str:
    cols = ["task", "variant", "mass", "method", "success", "planned", "run_s", "run_s_all", "compile_s",
            "final_error", "haptic_distance", "nodes", "rollouts", "paper"]
    head = {"run_s": "run s (successful)", "run_s_all": "run s (all)", "planned": "planner claimed"}
    cells = [[head.get(c, c) for c in cols]] + [["-" if r[c] is None else str(r[c]) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    lines = ["  ".join(row[i].ljust(widths[i]) for i in range(len(cols))) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ----------------------------------------------------------------------------
# The anytime picture: answer quality against compute time
# ----------------------------------------------------------------------------


def anytime_hapticrrt(task, seed: int, *, budget: int = 5000, chunks: int = 20, **_) -> dict:
    """HapticRRT's best haptic distance to the goal so far against run time, over a full tree.

    The tree grows all ``budget`` nodes (``stop_at_goal=False``) in ``chunks``
    compiled calls; at each chunk boundary the time (compilation excluded) and
    the least tree cost among the goal nodes grown so far (the path the
    planner would return if stopped there; RRT never rewires, so a node's cost
    is final when it is inserted). ``hd`` is None before the first goal node.
    """
    import jax

    from . import plan

    stamps = []
    r = plan(task, key=jax.random.key(int(seed)), max_nodes=budget, stop_at_goal=False,
             progress=lambda n, cap: stamps.append((time.perf_counter(), int(n))), progress_chunks=chunks)
    t0 = stamps[0][0]  # the first call comes after compilation
    goal = np.flatnonzero(r.goal)
    t, hd = [], []
    for ts, n in stamps[1:]:
        g = goal[goal < n]
        t.append(ts - t0)
        hd.append(float(r.cost[g].min()) if g.size else None)
    return {"t": t, "hd": hd, "compile_s": float(r.compile_s), "nodes": [n for _, n in stamps[1:]]}


def anytime_hapticrrt_opt(task, seed: int, *, budget: int = 5000, **_) -> dict:
    """Plan, then refine: the executed haptic distance of the current answer against run time.

    The refinement's :attr:`~hapticrrt_jax.RefineResult.history` offset by the
    plan's run time: first the plan's path, split or resampled and executed (where the
    refinement starts), then one point per round. Compilation excluded;
    ``hd`` empty when the plan failed.
    """
    import jax

    from . import plan, refine

    r = plan(task, key=jax.random.key(int(seed)), max_nodes=budget)
    if not r.goal_reached:
        return {"t": [], "hd": [], "compile_s": float(r.compile_s), "nodes": int(r.n)}
    f = refine(task, r)
    t = [float(r.run_s + ts) for ts in f.history[:, 0]]
    return {"t": t, "hd": [float(h) for h in f.history[:, 1]], "compile_s": float(r.compile_s + f.compile_s),
            "nodes": int(r.n), "refine_s": float(f.run_s)}


def anytime_dmp_bbo(task, seed: int, *, demo=None, dmp_sigma=None, **_) -> dict:
    """DMP-BBO's current answer against run time: the mean's pure haptic distance after each update.

    ``demo``: a demonstrated control path to start from (``dmp-bbo-demo``); ``dmp_sigma`` as
    :func:`run_dmp_bbo`'s.

    One compiled loop gives no per-update clock: update ``k`` is placed at
    ``run_s * (k + 1) / updates`` (every update costs the same K + 1
    rollouts). ``hd`` is None while the mean does not reach the goal.
    """
    from .baselines import dmp_bbo

    r = dmp_bbo.optimize(task, key=int(seed), demo=demo, **dmp_options(dmp_sigma))
    n = max(int(r.updates), 1)
    t = [float(r.run_s) * (k + 1) / n for k in range(int(r.updates))]
    hd = [float(h) if ok else None for h, ok in zip(r.haptic_curve, r.reached_curve)]
    return {"t": t, "hd": hd, "compile_s": float(r.compile_s), "updates": int(r.updates)}


def anytime_dmp_bbo_demo(task, seed: int, *, demo=None, dmp_sigma=None, **_) -> dict:
    """:func:`anytime_dmp_bbo` from a demonstration (required)."""
    if demo is None:
        raise ValueError("dmp-bbo-demo needs a demonstration for this task")
    return anytime_dmp_bbo(task, seed, demo=demo, dmp_sigma=dmp_sigma)


ANYTIME: dict[str, Callable] = {"hapticrrt": anytime_hapticrrt, "hapticrrt-opt": anytime_hapticrrt_opt,
                                "dmp-bbo": anytime_dmp_bbo, "dmp-bbo-demo": anytime_dmp_bbo_demo}


def anytime(tasks, methods, seeds, *, budget: int = 5000, demos=None, dmp_sigma=None) -> list[dict]:
    """Anytime curves ``{task, variant, method, seed, t, hd, ...}`` for every task, method and seed.

    ``demos``: ``{spec: path or (M, K) array}`` as :func:`run`'s (``dmp-bbo-demo`` needs one per task).
    """
    unknown = [m for m in methods if m not in ANYTIME]
    if unknown:
        raise ValueError(f"no anytime curve for {unknown}; available: {sorted(ANYTIME)}")
    out = []
    for spec in tasks:
        task, name, variant = load_spec(spec)
        for m in methods:
            for seed in seeds:
                demo = (demos or {}).get(spec)
                demo = load_demo(demo) if isinstance(demo, str) else demo
                c = ANYTIME[m](task, seed, budget=budget, demo=demo, dmp_sigma=dmp_sigma)
                out.append({"task": task.name, "variant": variant, "method": m, "seed": int(seed), **c})
    return out


def plot(records, path=None):
    """Haptic distance against run time (:func:`hapticrrt_jax.plot.plot_benchmark`), saved to ``path``."""
    from .plot import plot_benchmark

    fig = plot_benchmark(records)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


