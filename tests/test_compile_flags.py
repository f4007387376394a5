"""Seeded runs repeat whatever order the numba cache was filled in.

numba compiles a jitted callee with the flags its *caller* has (``fastmath``, ``error_model``,
``forceinline``, ``nrt``) unless the callee sets them itself, and ``cache=True`` keeps the first
compilation for every later caller. A shared kernel reached from a ``fastmath`` kernel and from
an unflagged one therefore came out with or without fused multiply-adds depending on which
compiled first, and estimates differed by 1.9e-5 between caches (BENCHMARKS.md §11). The rule
tested here closes that class of defect without a cold compile: every non-inlined kernel that a
flagged kernel reaches sets the inherited flags itself.
"""

from __future__ import annotations

import importlib
import pkgutil
import types
from collections.abc import Iterator

import numba
import pytest
from numba.core.registry import CPUDispatcher

import estimators
import f16_env

# The options numba's CPU target inherits from the caller when the callee does not set them
# (numba.core.cpu.CPUTargetOptions.finalize). ``nrt`` is on everywhere, so it cannot differ.
INHERITED = ("fastmath", "error_model", "forceinline")


def _package_dispatchers() -> dict[str, CPUDispatcher]:
    found: dict[str, CPUDispatcher] = {}
    for package in (f16_env, estimators):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            module = importlib.import_module(info.name)
            for name, obj in vars(module).items():
                if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module.__name__:
                    found[f"{module.__name__}.{name}"] = obj
    return found


def _callees(dispatcher: CPUDispatcher) -> Iterator[CPUDispatcher]:
    """The jitted functions ``dispatcher``'s source names, directly or as ``module.name``."""
    func = dispatcher.py_func
    code, scope = func.__code__, dict(func.__globals__)
    scope.update(zip(code.co_freevars, (cell.cell_contents for cell in func.__closure__ or ())))
    names = set(code.co_names) | set(code.co_freevars)
    for const in code.co_consts:  # nested code (generator expressions, closures)
        if isinstance(const, types.CodeType):
            names |= set(const.co_names)
    for name in names:
        obj = scope.get(name)
        if isinstance(obj, types.ModuleType):
            for attr in names:
                inner = getattr(obj, attr, None)
                if isinstance(inner, CPUDispatcher):
                    yield inner
        elif isinstance(obj, CPUDispatcher) and obj is not dispatcher:
            yield obj


def _is_inlined(dispatcher: CPUDispatcher) -> bool:
    # inline="always" is inlined in numba IR: it becomes part of each caller's own code.
    return dispatcher.targetoptions.get("inline", "never") == "always"


def flag_inheritance(dispatchers: dict[str, CPUDispatcher]) -> list[str]:
    """Every (caller, callee, option) where a shared callee would inherit a caller's flag."""
    problems = []
    for name, caller in dispatchers.items():
        flags = {key: caller.targetoptions[key] for key in INHERITED if key in caller.targetoptions}
        if not flags:
            continue
        seen, todo = set(), list(_callees(caller))
        while todo:
            callee = todo.pop()
            if id(callee) in seen:
                continue
            seen.add(id(callee))
            if _is_inlined(callee):
                todo.extend(_callees(callee))  # compiled into the caller: its callees are the caller's
                continue
            for key in flags:
                if key not in callee.targetoptions:
                    problems.append(f"{name} ({key}={flags[key]!r}) -> {callee.py_func.__qualname__} sets no {key}")
    return problems


def test_no_kernel_inherits_a_callers_flags():
    dispatchers = _package_dispatchers()
    assert any("fastmath" in d.targetoptions for d in dispatchers.values()), "the package has a fastmath kernel"
    assert flag_inheritance(dispatchers) == []


def test_the_check_finds_an_unflagged_shared_callee():
    # The shape of the defect BENCHMARKS.md §11 records: a fastmath caller and a shared kernel.
    @numba.njit
    def shared(a):
        return a * 2.0 + 1.0

    @numba.njit(inline="always")
    def helper(a):
        return shared(a)

    @numba.njit(fastmath={"contract"})
    def caller(a):
        return helper(a)

    problems = flag_inheritance({"caller": caller})
    assert len(problems) == 1 and "shared sets no fastmath" in problems[0]

    @numba.njit(fastmath={"contract"})
    def flagged(a):
        return a * 2.0 + 1.0

    @numba.njit(fastmath={"contract"})
    def caller_of_flagged(a):
        return flagged(a)

    assert flag_inheritance({"caller": caller_of_flagged}) == []


@pytest.mark.parametrize("name", ["estimators.laws._joint_gn_row"])
def test_the_flagged_law_is_seen(name):
    # The walk must reach the Cholesky factorisation the law shares with the refinement.
    dispatchers = _package_dispatchers()
    reached = {callee.py_func.__qualname__ for callee in _callees(dispatchers[name])}
    assert "_cholesky_lower" in reached
