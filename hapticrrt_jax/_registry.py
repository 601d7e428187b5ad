"""Finding tasks: built-in names (the ``hapticrrt_jax.tasks`` package) or task files."""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Callable, Mapping
from typing import Any

from ._task import Task


#: The built-in tasks: name -> (module, variant names). Data, so that listing them imports no
#: task (tests/test_cli.py checks it against each module's ``variants``).
BUILTIN: dict[str, tuple[str, tuple[str, ...]]] = {
    "book": ("hapticrrt_jax.tasks.book", ("big", "x+0.025", "x+0.05", "x-0.025", "x-0.05", "x0")),
    "clip": ("hapticrrt_jax.tasks.clip", ("clipboard", "clothespin1", "clothespin3", "clothespin5")),
    "pendulum": ("hapticrrt_jax.tasks.pendulum", ("heavy", "light")),
    "pendulum_impedance": ("hapticrrt_jax.tasks.pendulum_impedance", ("heavy", "light")),
    "pendulum_push": ("hapticrrt_jax.tasks.pendulum_push", ("heavy", "light")),
}

# Tasks registered at run time (register_task): name -> (task or factory, {variant: task or factory}).
_REGISTERED: dict[str, tuple[Any, dict[str, Any]]] = {}


def register_task(name: str, task: Task | Callable[[], Task], variants: Mapping[str, Any] | None = None) -> None:
    """Make a task loadable by name (``load_task(name)``, ``hapticrrt plan name`` in this process).

    ``task``: a :class:`Task`, or a callable without arguments that returns one
    (called on each load: building a task compiles nothing, but a factory defers
    even that). ``variants``: named Tasks or factories, ``load_task(name,
    variant)``. A built-in name cannot be replaced; registering a name again
    replaces the earlier registration. As brax's ``register_environment``.
    """
    if not isinstance(name, str) or not name or _is_file_spec(name):
        raise ValueError(f"a task name is a non-empty string that is not a path, got {name!r}")
    if name in BUILTIN:
        raise ValueError(f"{name!r} is a built-in task")
    if not (isinstance(task, Task) or callable(task)):
        raise TypeError(f"task must be a Task or a callable returning one, got {type(task).__name__}")
    _REGISTERED[name] = (task, dict(variants or {}))


def builtin_tasks() -> list[str]:
    """Names of the built-in tasks and of those registered with :func:`register_task`."""
    return sorted(set(BUILTIN) | set(_REGISTERED))


def _made(obj) -> Task:
    return obj if isinstance(obj, Task) else obj()


def _is_file_spec(name_or_path: str) -> bool:
    return name_or_path.endswith(".py") or os.sep in name_or_path or os.path.exists(name_or_path)


def task_source(name_or_path: str) -> str:
    """What loads the task again from another folder: a built-in name as is, a task file as its absolute path."""
    return os.path.abspath(name_or_path) if _is_file_spec(name_or_path) else name_or_path


def _load_module(name_or_path: str):
    if _is_file_spec(name_or_path):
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
    if name_or_path not in BUILTIN:
        raise ValueError(f"unknown task {name_or_path!r}: not a file, and not one of the built-in "
                         f"or registered tasks {builtin_tasks()}")
    return importlib.import_module(BUILTIN[name_or_path][0])


def load_task(name_or_path: str, variant: str | None = None) -> Task:
    """A task by built-in name (``"pendulum"``) or by the path of a task file.

    A task file defines a module-level ``task`` (a :class:`Task`); it may also
    define ``variants``, a dict of named Tasks, selected with ``variant``.
    """
    if name_or_path in _REGISTERED:
        task, variants = _REGISTERED[name_or_path]
        if variant is None:
            return _checked(_made(task), name_or_path)
        if variant not in variants:
            raise ValueError(f"task {name_or_path!r} has no variant {variant!r}; variants: {sorted(variants)}")
        return _checked(_made(variants[variant]), name_or_path)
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


def _checked(task, name) -> Task:
    if not isinstance(task, Task):
        raise ValueError(f"the task registered as {name!r} gave a {type(task).__name__}, not a hapticrrt_jax.Task")
    return task


def task_variants(name_or_path: str) -> list[str]:
    """Names of the variants of a task (may be empty).

    Built-in and registered tasks: from the registry, importing nothing. A
    task file: its module-level ``variants`` (the file is imported; a task
    file's import compiles nothing).
    """
    if name_or_path in BUILTIN:
        return sorted(BUILTIN[name_or_path][1])
    if name_or_path in _REGISTERED:
        return sorted(_REGISTERED[name_or_path][1])
    return sorted(getattr(_load_module(name_or_path), "variants", {}) or {})
