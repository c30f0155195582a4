"""The fast subset of the robustness matrix (``benchmarks/robustness_matrix.py --fast``).

Every case runs the real console script (``python -m hoflon_cli.cli.main``) in a subprocess, on
its own copy of a prepared store: the session's toy store plus two poly rollouts and a report.
A case is handled cleanly when the command fails with one ``error:`` line naming the problem (or
dies of the SIGKILL it was sent), shows no traceback, and leaves the store with the same listing,
the same bytes and a passing ``store verify`` (the benchmark's docstring has the details).

The subset is a handful of cases per command: a bad dataset file, a bad reference, a tampered
artifact, a bad option, a read-only store, a write that fails half-way and a process killed or
interrupted mid-write. The whole matrix (about 290 cases) is
``.venv/bin/python benchmarks/robustness_matrix.py``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

MATRIX_FILE = Path(__file__).resolve().parents[2] / "benchmarks" / "robustness_matrix.py"
JOBS = 2
"""Cases run at the same time (each waits on its own subprocess)."""


def _load_matrix() -> ModuleType:
    spec = importlib.util.spec_from_file_location("hoflon_robustness_matrix", MATRIX_FILE)
    assert spec is not None and spec.loader is not None, MATRIX_FILE
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


matrix = _load_matrix()
ALL_CASES = matrix.build_cases()
FAST = matrix.select(ALL_CASES, fast=True)


def _case_id(case: Any) -> str:
    return f"{case.command}: {case.name}"


@pytest.fixture(scope="module")
def outcomes(toy_store: Path, request: pytest.FixtureRequest) -> dict[int, Any]:
    """Run the selected cases of this module once, ``JOBS`` at a time; outcomes by ``id(case)``.

    Only the cases whose tests are collected run (``-k`` picks a few without running them all).
    """
    wanted = set()
    for item in request.session.items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if item.path == request.path and "case" in params:
            wanted.add(id(params["case"]))
    cases = [c for c in FAST if id(c) in wanted]
    if not matrix.readonly_supported():
        cases = [c for c in cases if c.mode != "readonly"]
    with matrix.open_matrix(base=toy_store) as prepared:
        done = matrix.run_cases(cases, prepared, jobs=JOBS)
    return {id(outcome.case): outcome for outcome in done}


@pytest.mark.parametrize("case", [pytest.param(c, id=_case_id(c)) for c in FAST])
def test_a_bad_input_is_handled_cleanly(case: Any, outcomes: dict[int, Any]) -> None:
    if case.mode == "readonly" and not matrix.readonly_supported():
        pytest.skip("root without setpriv cannot run a command as an unprivileged user")
    outcome = outcomes[id(case)]
    assert outcome.clean, (
        f"{_case_id(case)}: {'; '.join(outcome.problems)} "
        f"(exit code {outcome.returncode}; stderr: {outcome.stderr!r})"
    )


def test_the_fast_subset_names_real_cases_and_covers_every_command() -> None:
    names = {(c.command, c.name) for c in ALL_CASES}
    assert sorted(matrix.FAST_CASES - names) == []  # no stale names
    assert len(FAST) == len(matrix.FAST_CASES)
    assert {c.command for c in FAST} == {c.command for c in ALL_CASES}  # every command
    # every kind of failure but SIGINT (see FAST_CASES) at least once
    assert {c.mode for c in FAST} == {"error", "readonly", "fsize", "kill"}
    writers = {c.command for c in ALL_CASES if c.mode == "kill"}  # the artifact-writing ones
    assert len({c.command for c in FAST if c.mode == "kill"}) >= 3
    assert {c.command for c in FAST if c.mode == "kill"} <= writers
