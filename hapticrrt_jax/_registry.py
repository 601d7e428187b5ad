"""Finding tasks: built-in names (the ``hapticrrt_jax.tasks`` package) or task files."""

from __future__ import annotations

import importlib
import importlib.resources
import importlib.util
import os
import sys

from ._task import Task


def builtin_tasks() -> list[str]:
    """Names of the built-in tasks (files of ``hapticrrt_jax.tasks``)."""
    root = importlib.resources.files("hapticrrt_jax.tasks")
    names = []
    for entry in root.iterdir():
        n = entry.name
        if n.endswith(".py") and not n.startswith("_"):
            names.append(n[:-3])
    return sorted(names)


def _load_module(name_or_path: str):
    if name_or_path.endswith(".py") or os.sep in name_or_path or os.path.exists(name_or_path):
        path = os.path.abspath(name_or_path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"task file not found: {name_or_path}")
        mod_name = "hapticrrt_user_task_" + os.path.splitext(os.path.basename(path))[0]
        spec = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception:
            sys.modules.pop(mod_name, None)
            raise
        return module
    if name_or_path not in builtin_tasks():
        raise ValueError(f"unknown task {name_or_path!r}: not a file, and not one of the built-in "
                         f"tasks {builtin_tasks()}")
    return importlib.import_module(f"hapticrrt_jax.tasks.{name_or_path}")


def load_task(name_or_path: str, variant: str | None = None) -> Task:
    """A task by built-in name (``"pendulum"``) or by the path of a task file.

    A task file defines a module-level ``task`` (a :class:`Task`); it may also
    define ``variants``, a dict of named Tasks, selected with ``variant``.
    """
    module = _load_module(name_or_path)
    if variant is not None:
        variants = getattr(module, "variants", None) or {}
        if variant not in variants:
            raise ValueError(f"task {name_or_path!r} has no variant {variant!r}; "
                             f"variants: {sorted(variants)}")
        task = variants[variant]
    else:
        task = getattr(module, "task", None)
    if not isinstance(task, Task):
        raise ValueError(f"{name_or_path!r} does not define a module-level `task` (a hapticrrt_jax.Task)")
    return task


def task_variants(name_or_path: str) -> list[str]:
    """Names of the variants a task file defines (may be empty)."""
    return sorted(getattr(_load_module(name_or_path), "variants", {}) or {})
