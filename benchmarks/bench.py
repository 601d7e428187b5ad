"""Batch benchmark of planners over tasks, seeds and masses (``hapticrrt bench`` as a script).

    python benchmarks/bench.py --tasks pendulum_impedance,pendulum_push --methods hapticrrt,atlas-rrt \
        --masses 0.1,0.5 --seeds 10 --json mass_study.jsonl [--resume] [--plot mass_study.png]

Every run's control path is executed under the task's potential with the
run's mass and judged against the task's goal (the same test for every
method); see :mod:`hapticrrt_jax.bench`. Prints successes, median (min-max)
run time (compile apart), final error and haptic distance per task, mass and
method, beside the paper's Table I.
"""

import sys

from hapticrrt_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
