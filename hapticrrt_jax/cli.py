"""Command line: ``hapticrrt plan | optimize | bench | branches | plot | tasks``.

Errors are one line on stderr and a non-zero exit code; ``--debug`` shows the
traceback. The commands that compile (plan, optimize, bench, plot) use JAX's
persistent compilation cache (:func:`hapticrrt_jax.enable_compilation_cache`),
so a second run on the same task loads its planner instead of compiling it;
``--no-cache`` turns that off, ``--cache-dir`` picks the folder.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time


class _Progress:
    """A one-line progress bar on stderr, shown only once a run passes ``delay`` seconds."""

    def __init__(self, label: str, delay: float = 2.0, stream=None, unit: str = "nodes"):
        self.label = label
        self.unit = unit
        self.delay = delay
        self.stream = stream or sys.stderr
        self.t0 = None
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if self.t0 is None:  # the clock starts with the run, after compilation
            self.t0 = time.perf_counter()
        elapsed = time.perf_counter() - self.t0
        if elapsed < self.delay and done < total:
            return
        if not self.shown and done >= total and elapsed < self.delay:
            return
        self.shown = True
        width = 30
        frac = min(1.0, done / max(total, 1))
        bar = "#" * int(round(frac * width))
        self.stream.write(f"\r{self.label} [{bar:<{width}}] {done}/{total} {self.unit} {elapsed:5.1f}s")
        self.stream.flush()

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def _force_limit_arg(text: str):
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None
    if any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"force limits must be positive, got {text!r}")
    return values[0] if len(values) == 1 else values


def _cmd_plan(args) -> int:
    import jax

    from . import load_task, plan

    task = load_task(args.task, args.variant)
    overrides = {k: getattr(args, k) for k in ("batch", "lanes", "epsilon", "max_length", "z_weight", "goal_connect",
                                             "force_limit", "goal_steer", "connect")
                 if getattr(args, k) is not None}
    # a progress bar only on a terminal: its chunked calls cost short plans several times their run time
    progress = None if args.no_progress or not sys.stderr.isatty() else _Progress(f"planning {task.name}")
    # what the wait is: the planner's compile (seconds) comes before any node
    sys.stderr.write(f"compiling the planner for {task.name} (N={task.N}, K={task.K}) ..."
                     + ("\r" if sys.stderr.isatty() else "\n"))
    sys.stderr.flush()
    ahead = None
    if args.refine:
        # the refinement's programs (its descent, the rollout of its paths) compile in a worker
        # thread beside the planner's compile, instead of after the plan
        import concurrent.futures

        from ._refine import compile_ahead

        ahead = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hapticrrt-refine-ahead")
        compile_ahead(task, executor=ahead)
    result = plan(task, key=jax.random.key(args.seed), max_nodes=args.nodes,
                  stop_at_goal=not args.full, progress=progress, **overrides)
    if progress is not None:
        progress.close()
    # how to load the task again (hapticrrt plot needs the potential for some pictures)
    from ._registry import task_source

    result.config["source"] = {"task": task_source(args.task), "variant": args.variant}
    if args.out:
        result.save(args.out)
    summary = result.summary()
    summary["seed"] = args.seed
    path = result.control_path
    improved = []   # paths drawn beside the plan's
    if args.shortcut and result.goal_reached:
        from . import shortcut

        sc = shortcut(task, result.control_path, tries=args.shortcut, moves=args.shortcut, seed=args.seed)
        path = sc.control_path
        improved.append(sc)
        summary["shortcut"] = {"haptic_distance": sc.haptic_distance, "planned_haptic_distance":
                               sc.haptic_distance_before, "path_nodes": int(sc.kept.size), "tries": sc.tries,
                               "accepted": sc.accepted, "moved": sc.moved, "run_s": sc.run_s,
                               "compile_s": sc.compile_s}
    if args.refine and result.goal_reached:
        from . import refine

        if not args.json:
            print(f"refining the path on {task.name} ...", file=sys.stderr)
        rf = refine(task, path)
        path = rf.control_path
        improved.append(rf)
        summary["refine"] = {"haptic_distance": rf.haptic_distance, "start_haptic_distance":
                             rf.haptic_distance_before, "knots": int(len(rf.control_path)), "steps": rf.steps,
                             "rounds": rf.rounds, "kept": rf.kept, "run_s": rf.run_s, "compile_s": rf.compile_s}
    if ahead is not None:
        # (no refinement: a compile not started is cancelled; the exit waits for one under way)
        ahead.shutdown(wait=False, cancel_futures=True)
    if args.plot:
        from .plot import plot_tree

        fig = plot_tree(result, paths=improved)
        fig.savefig(args.plot, dpi=120)
    if args.path_out:
        if not result.goal_reached:
            print(f"hapticrrt: goal not reached, no control path written to {args.path_out}", file=sys.stderr)
        else:
            header = ("control path of HapticRRT" + (" after shortcuts" if "shortcut" in summary else "")
                      + (" refined" if "refine" in summary else "")
                      + f", task {task.name}, seed {args.seed}; columns: "
                      + ", ".join(task.u_names or [f"u{k}" for k in range(task.K)]))
            import numpy as np

            np.savetxt(args.path_out, path, delimiter=",", header=header)
            summary["path_out"] = args.path_out
    if args.out:
        summary["out"] = args.out
    if args.plot:
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary))
    else:
        hd = summary["haptic_distance"]
        print(f"task {task.name}: {summary['nodes']} nodes, {summary['dead_ends']} dead ends, "
              f"goal {'reached' if summary['goal_reached'] else 'NOT reached'}"
              + (f", haptic distance {hd:.4g} over {summary['path_nodes'] - 1} edges" if hd is not None else ""))
        print(f"compile {summary['compile_s']:.2f} s, run {summary['run_s'] * 1e3:.1f} ms "
              f"({summary['extensions']} extensions in {summary['iterations']} iterations)")
        if "shortcut" in summary:
            sc = summary["shortcut"]
            print(f"shortcuts: haptic distance {sc['planned_haptic_distance']:.4g} -> {sc['haptic_distance']:.4g} "
                  f"over {sc['path_nodes'] - 1} edges ({sc['accepted']} of {sc['tries']} tries and "
                  f"{sc['moved']} moves kept, "
                  f"{sc['run_s']:.2f} s, compile {sc['compile_s']:.2f} s)")
        if "refine" in summary:
            rf = summary["refine"]
            print(f"refined: haptic distance {rf['start_haptic_distance']:.4g} -> {rf['haptic_distance']:.4g} "
                  f"over {rf['knots'] - 1} segments ({rf['steps']} descent steps, {rf['kept']} of {rf['rounds']} "
                  f"rounds kept, {rf['run_s']:.2f} s, compile {rf['compile_s']:.2f} s)")
        if args.out:
            print(f"tree saved to {args.out}")
        if "path_out" in summary:
            print(f"control path saved to {args.path_out}")
        if args.plot:
            print(f"picture saved to {args.plot}")
    return 0


def _csv(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _cmd_bench(args) -> int:
    from . import bench

    given = [args.coordinator is not None, args.num_processes is not None, args.process_id is not None]
    if any(given):
        if not all(given):
            raise ValueError("--coordinator, --num-processes and --process-id go together")
        bench.init_distributed(args.coordinator, args.num_processes, args.process_id)

    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    masses = [float(m) for m in _csv(args.masses)] if args.masses else None
    progress = None if args.no_progress else _Progress("benchmark", delay=0.0, unit="runs")
    demos = {}
    for item in args.dmp_demo or []:
        spec, sep, path = item.partition("=")
        if not sep or not spec or not path:
            raise ValueError(f"--dmp-demo wants TASK[:VARIANT]=FILE, got {item!r}")
        demos[spec.strip()] = path.strip()
    records = bench.run(_csv(args.tasks), _csv(args.methods), seeds, masses=masses, json_path=args.json,
                        resume=args.resume, progress=progress, budget=args.budget, atlas_time=args.atlas_time,
                        demos=demos, dmp_sigma=args.dmp_sigma)
    if progress is not None:
        progress.close()
    print(bench.format_table(bench.summarize(records)))
    if args.plot:
        bench.plot(records, args.plot)
        print(f"plot saved to {args.plot}")
    if args.json:
        print(f"records in {args.json}")
    if args.anytime:
        from .plot import plot_anytime

        methods = [m for m in _csv(args.methods) if m in bench.ANYTIME]
        curves = bench.anytime(_csv(args.tasks), methods, seeds, budget=args.budget, demos=demos,
                               dmp_sigma=args.dmp_sigma)
        for c in curves:
            done = [(t, h) for t, h in zip(c["t"], c["hd"]) if h is not None]
            print(f"anytime {c['task']} {c['method']} seed {c['seed']}: "
                  + (f"first answer at {done[0][0]:.3g} s (haptic distance {done[0][1]:.4g}), "
                     f"last {done[-1][1]:.4g} at {c['t'][-1]:.3g} s" if done else "no answer"))
        plot_anytime(curves).savefig(args.anytime, dpi=110)
        print(f"anytime plot saved to {args.anytime}")
    return 0


def _cmd_optimize(args) -> int:
    from . import load_task
    from .baselines import dmp_bbo
    from .bench import dmp_options, load_demo

    task = load_task(args.task, args.variant)
    demo = load_demo(args.demo) if args.demo else None
    r = dmp_bbo.optimize(task, key=args.seed, samples=args.samples, max_updates=args.updates, demo=demo,
                         **dmp_options(args.sigma))
    summary = r.summary()
    summary["seed"] = args.seed
    if args.demo:
        summary["demo"] = args.demo
    if args.plot:
        from .plot import plot_learning_curve

        fig = plot_learning_curve(r, title=f"DMP-BBO on {task.name}")
        fig.savefig(args.plot, dpi=110)
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"task {task.name}: goal {'reached' if r.goal_reached else 'NOT reached'}, haptic distance "
              f"{r.haptic_distance:.4g}, {r.updates} updates ({r.rollouts} rollouts), "
              f"{'converged' if r.converged else 'stopped at the update limit'}")
        print(f"compile {r.compile_s:.2f} s, run {r.run_s:.2f} s")
    return 0


def _ints(text: str) -> list[int]:
    return [int(x) for x in _csv(text)]


def _cmd_branches(args) -> int:
    from . import load
    from ._branches import branches

    r = load(args.tree)
    kw = {"z_dims": _ints(args.z_dims)} if args.z_dims else {}
    b = branches(r, neighbours=args.neighbours, jump=args.jump, **kw)
    if args.json:
        print(json.dumps(b.summary()))
        return 0
    zn = (r.config.get("task") or {}).get("z_names") or [f"z[{i}]" for i in range(r.z.shape[1])]
    print(f"{r.n} nodes, {len(b)} branches ({int((b.labels < 0).sum())} nodes unlabelled)")
    for br in b:
        co = [int(j) for j in range(len(b)) if j != br.label and b.jumps[br.label, j] > 0]
        zr = ", ".join(f"{zn[i].split(' (')[0]} [{lo:.4g}, {hi:.4g}]"
                       for i, (lo, hi) in enumerate(zip(br.z_min, br.z_max)))
        print(f"branch {br.label}: {br.size} nodes, W [{br.W_min:.4g}, {br.W_max:.4g}], "
              f"goal {'yes' if br.goal else 'no'}, {br.dead_ends} dead ends"
              + (f", coexists with {co}" if co else "") + f"; {zr}")
    return 0


_PLOT_KINDS = ("tree", "manifold", "ellipses", "mesh", "forces", "object")


def _source_task(r, args):
    from . import load_task

    if args.task:
        return load_task(args.task, args.variant)
    src = r.config.get("source")
    if not src:
        return None
    return load_task(src["task"], src.get("variant"))


def _cmd_plot(args) -> int:
    from . import load
    from . import plot as P
    from ._branches import branches

    r = load(args.tree)
    u_dims = tuple(_ints(args.u_dims)) if args.u_dims else (0, 1)
    k = args.kind
    if k == "tree":
        fig = P.plot_tree(r, u_dims=u_dims, color_by=args.z_dim)
    elif k == "manifold":
        task = _source_task(r, args) if r.z.shape[1] == 1 else None
        fig = P.plot_manifold(r, task, z_dim=args.z_dim, u_dims=u_dims, branches=branches(r))
    elif k == "ellipses":
        task = _source_task(r, args)
        if task is None:
            raise ValueError("ellipses need the task's potential: pass --task (the tree was not saved by "
                             "`hapticrrt plan`)")
        b = branches(r)
        nodes = None
        if args.branch is not None:
            if not 0 <= args.branch < len(b):
                raise ValueError(f"--branch must be in 0..{len(b) - 1}")
            nodes = b[args.branch].nodes[~r.dead_end[b[args.branch].nodes]]
        fig = P.plot_metric_ellipses(task, r, nodes=nodes, u_dims=u_dims)
    elif k == "mesh":
        fig = P.plot_branch_mesh(r, branches(r), z_dim=args.z_dim, u_dims=u_dims)
    elif k == "forces":
        fig = P.plot_forces(r)
    else:
        xy = tuple(_ints(args.xy)) if args.xy else (0, 1)
        fig = P.plot_object_path(r, xy=xy, theta=args.theta)
    fig.savefig(args.out, dpi=args.dpi)
    print(f"{k} picture of {args.tree} saved to {args.out}")
    return 0


def _cmd_tasks(args) -> int:
    from ._registry import builtin_tasks, task_variants

    for name in builtin_tasks():
        v = task_variants(name)
        print(name + (f"  (variants: {', '.join(v)})" if v else ""))
    return 0


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def _nonnegative_int(text: str) -> int:
    v = int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {v}")
    return v


def _positive_float(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def _fraction(text: str) -> float:
    v = float(text)
    if not (0.0 <= v <= 1.0):
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def _add_cache_options(parser) -> None:
    parser.add_argument("--cache-dir", default=None,
                        help="folder of the persistent compilation cache (default: $HAPTICRRT_CACHE_DIR, "
                             "$JAX_COMPILATION_CACHE_DIR, else ~/.cache/hapticrrt_jax/xla)")
    parser.add_argument("--no-cache", action="store_true",
                        help="compile everything anew, without the persistent compilation cache")


def _setup_cache(args) -> None:
    """The persistent compilation cache, for the commands that compile (on unless ``--no-cache``)."""
    if not hasattr(args, "no_cache"):
        return
    from ._cache import disable_compilation_cache, enable_compilation_cache

    if args.no_cache:
        disable_compilation_cache()
    else:
        enable_compilation_cache(args.cache_dir)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hapticrrt", description="HapticRRT planning on the equilibrium manifold")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", required=True)

    pp = sub.add_parser("plan", help="grow a HapticRRT tree on a task")
    pp.add_argument("task", help="built-in task name (see `hapticrrt tasks`) or path of a task file")
    pp.add_argument("--variant", default=None, help="named variant of the task (e.g. heavy)")
    pp.add_argument("--nodes", type=_positive_int, default=None,
                    help="node budget (default: the task's settings.max_nodes, else 1000)")
    pp.add_argument("--batch", type=_positive_int, default=None,
                    help="extensions per iteration (default: the task's setting, else 32)")
    pp.add_argument("--lanes", choices=("vmap", "map"), default=None,
                    help="an iteration's extensions as one vectorised solve (vmap) or one after another "
                         "(map; faster on a CPU for costly potentials); default: the task's setting, else vmap")
    pp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    pp.add_argument("--epsilon", type=_positive_float, default=None, help="haptic distance per extension")
    pp.add_argument("--max-length", type=_positive_float, default=None,
                    help="longest control travel of one extension (units of u)")
    pp.add_argument("--z-weight", type=float, default=None,
                    help="weight of the object state in the nearest-node distance (default 0: control only)")
    pp.add_argument("--goal-connect", type=float, default=None,
                    help="probability of a greedy extension from the node nearest the goal towards the goal's "
                         "controls (default: the task's setting, else 0)")
    pp.add_argument("--goal-steer", type=_fraction, default=None,
                    help="probability that a lane is steered towards the goal through the manifold's "
                         "sensitivity dz*/du (default: the task's setting, else 0.1; 0: the paper's planner)")
    pp.add_argument("--connect", type=_positive_int, default=None,
                    help="most chained extensions of one steered lane per iteration (default 64)")
    pp.add_argument("--force-limit", type=_force_limit_arg, default=None, metavar="F[,F...]",
                    help="largest control force |dW/du| per control coordinate, one value or one per "
                         "coordinate (default: the task's setting, else none); nodes beyond it are dead ends")
    pp.add_argument("--full", action="store_true", help="grow all --nodes instead of stopping at the goal")
    pp.add_argument("--shortcut", type=_nonnegative_int, default=0, metavar="TRIES",
                    help="shorten the path by this many random shortcuts, then as many vertex moves "
                         "(hapticrrt_jax.shortcut; default 0: none)")
    pp.add_argument("--refine", action="store_true",
                    help="then shorten the path by gradient descent through the equilibrium map (hapticrrt_jax.refine; "
                         "after --shortcut if both; its programs compile beside the planner's); --plot draws it beside the "
                         "planned path")
    pp.add_argument("--path-out", default=None,
                    help="save the control path (after --shortcut / --refine) as CSV, one control per row")
    pp.add_argument("--out", default=None, help="save the tree as .npz")
    pp.add_argument("--plot", default=None, help="save a picture of the tree (PNG)")
    pp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    pp.add_argument("--no-progress", action="store_true", help="no progress bar")
    pp.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    _add_cache_options(pp)
    pp.set_defaults(func=_cmd_plan)

    po = sub.add_parser("optimize", help="DMP-BBO baseline on a task")
    po.add_argument("task", help="built-in task name or path of a task file")
    po.add_argument("--variant", default=None)
    po.add_argument("--seed", type=int, default=0)
    po.add_argument("--samples", type=_positive_int, default=16, help="rollouts per update (default 16)")
    po.add_argument("--updates", type=_positive_int, default=100, help="maximum updates (default 100)")
    po.add_argument("--demo", default=None,
                    help="a demonstrated control path (M x K; .npy, or text with commas or blanks) from the "
                         "task's start control: the DMP is fitted to it before optimising")
    po.add_argument("--sigma", type=_positive_float, default=None,
                    help="exploration: initial standard deviation of the weights, relative to the control box "
                         "(default 0.2; the book from its demonstration: 0.01)")
    po.add_argument("--plot", default=None, help="save the learning curve (PNG)")
    po.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    _add_cache_options(po)
    po.set_defaults(func=_cmd_optimize)

    pb = sub.add_parser("bench", help="batch benchmark of planners over tasks, seeds and masses")
    pb.add_argument("--tasks", required=True, help="comma-separated task[:variant] names")
    pb.add_argument("--methods", default="hapticrrt",
                    help="comma-separated: hapticrrt, hapticrrt-paper (no goal steering), hapticrrt-shortcut (its "
                         "path shortened by random shortcuts, hapticrrt_jax.shortcut), hapticrrt-opt (its path refined by "
                         "gradient descent, hapticrrt_jax.refine), atlas-rrt, dmp-bbo, dmp-bbo-batched (all seeds as one "
                         "vmap), dmp-bbo-demo and dmp-bbo-demo-batched (from a DMP fitted to --dmp-demo)")
    pb.add_argument("--seeds", type=_positive_int, default=10, help="number of seeds (default 10)")
    pb.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    pb.add_argument("--masses", default=None, help="comma-separated values of the task parameter m (kg)")
    pb.add_argument("--budget", type=_positive_int, default=5000, help="HapticRRT node budget (default 5000)")
    pb.add_argument("--atlas-time", type=_positive_float, default=10.0, help="AtlasRRT time limit, s")
    pb.add_argument("--json", default=None, help="append one JSON object per run to this .jsonl file")
    pb.add_argument("--resume", action="store_true", help="skip the runs already in --json")
    pb.add_argument("--plot", default=None, help="save haptic distance vs run time (PNG)")
    pb.add_argument("--anytime", default=None,
                    help="also grow full trees / full DMP-BBO runs and save haptic distance of the current "
                         "answer against run time (PNG); hapticrrt, hapticrrt-opt (plan, then refine), dmp-bbo and "
                         "dmp-bbo-demo only")
    pb.add_argument("--dmp-demo", action="append", default=None, metavar="TASK=FILE",
                    help="demonstrated control path for dmp-bbo-demo[-batched] on TASK[:VARIANT] (as optimize --demo); "
                         "repeat per task")
    pb.add_argument("--dmp-sigma", type=_positive_float, default=None,
                    help="the DMP-BBO methods' exploration sigma (as optimize --sigma; default 0.2)")
    pb.add_argument("--no-progress", action="store_true", help="no progress bar")
    pb.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="several processes (jax.distributed): process 0's address, the same on every process")
    pb.add_argument("--num-processes", type=_positive_int, default=None, help="several processes: how many")
    pb.add_argument("--process-id", type=int, default=None, help="several processes: this one's index, 0..N-1")
    _add_cache_options(pb)
    pb.set_defaults(func=_cmd_bench)

    pr = sub.add_parser("branches", help="label the nodes of a saved tree with manifold branches")
    pr.add_argument("tree", help="a tree saved by `hapticrrt plan --out`")
    pr.add_argument("--json", action="store_true", help="one JSON list on stdout, an object per branch")
    pr.add_argument("--neighbours", type=_positive_int, default=10, help="neighbours per node (default 10)")
    pr.add_argument("--jump", type=_positive_float, default=0.1,
                    help="least normalised state difference of a jump (default 0.1)")
    pr.add_argument("--z-dims", default=None, help="comma-separated z coordinates that tell branches apart")
    pr.set_defaults(func=_cmd_branches)

    pq = sub.add_parser("plot", help="pictures of a saved tree")
    pq.add_argument("tree", help="a tree saved by `hapticrrt plan --out`")
    pq.add_argument("--kind", choices=_PLOT_KINDS, default="tree",
                    help="tree (control space), manifold (3-D tree), ellipses (haptic metric), mesh "
                         "(branch surfaces of z and W), forces (-Wu along the path), object (object path)")
    pq.add_argument("--out", required=True, help="PNG file to write")
    pq.add_argument("--task", default=None, help="task to load the potential from (default: the one "
                                                  "`hapticrrt plan` recorded)")
    pq.add_argument("--variant", default=None)
    pq.add_argument("--z-dim", type=int, default=0, help="z coordinate drawn (default 0)")
    pq.add_argument("--u-dims", default=None, help="two comma-separated control coordinates (default 0,1)")
    pq.add_argument("--branch", type=int, default=None, help="ellipses on this branch only")
    pq.add_argument("--xy", default=None, help="object path: z coordinates of x and y (default 0,1)")
    pq.add_argument("--theta", type=int, default=None, help="object path: z coordinate of the angle")
    pq.add_argument("--dpi", type=_positive_int, default=110)
    _add_cache_options(pq)
    pq.set_defaults(func=_cmd_plot)

    pt = sub.add_parser("tasks", help="list the built-in tasks")
    pt.set_defaults(func=_cmd_tasks)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _setup_cache(args)
        return args.func(args)
    except KeyboardInterrupt:
        print("hapticrrt: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI's one-line error contract
        if getattr(args, "debug", False):
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        print(f"hapticrrt: error: {type(exc).__name__}: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
