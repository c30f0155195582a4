"""The architecture is checked by tools, not reviewers (docs/architecture.md).

- the import contracts in pyproject.toml hold, and they bite: an injected store -> plants import
  or an upward import breaks them;
- commands stay thin: no function under ``hoflon_cli/cli/`` is longer than 40 lines;
- no module is longer than 600 lines unless its docstring says why.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "hoflon_cli"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` on the package copy under ``tree`` (with the repository's contracts)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(ROOT / "pyproject.toml"), "--no-cache"],
        cwd=tree, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tree = tmp_path_factory.mktemp("arch")
    shutil.copytree(PACKAGE, tree / "hoflon_cli", ignore=shutil.ignore_patterns("__pycache__"))
    return tree


def test_the_import_contracts_hold(package_copy: Path) -> None:
    result = _lint(package_copy)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("store/refs.py", "import hoflon_cli.plants.registry", "stand at the side"),
        ("config.py", "import hoflon_cli.plants", "stand at the side"),
        ("control/decision.py", "import hoflon_cli.store", "nothing touches the store"),
        ("plants/loops.py", "import hoflon_cli.policies.pi", "Layers"),
        ("data/rollout.py", "import hoflon_cli.learn.returns", "Layers"),
    ],
)
def test_an_import_across_the_layers_breaks_a_contract(
    package_copy: Path, tmp_path: Path, module: str, line: str, contract: str
) -> None:
    tree = tmp_path / "tree"
    shutil.copytree(package_copy, tree)
    path = tree / "hoflon_cli" / module
    path.write_text(path.read_text() + f"\n{line}  # injected by the test\n")
    result = _lint(tree)
    assert result.returncode != 0
    summary = " ".join(result.stdout.split("Contracts:")[0].split())  # undo the line wrapping
    verdicts = re.findall(r"(\S[^.]*?) (KEPT|BROKEN)", summary)
    assert any(contract in name and verdict == "BROKEN" for name, verdict in verdicts), summary


def _functions(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            first = min([d.lineno for d in node.decorator_list] + [node.lineno])
            found.append((node.name, int(node.end_lineno or first) - first + 1))
    return found


def test_commands_are_thin() -> None:
    long = [
        f"{path.name}:{name} ({n} lines)"
        for path in sorted((PACKAGE / "cli").glob("*.py"))
        for name, n in _functions(path)
        if n > 40
    ]
    assert not long, "functions over 40 lines under hoflon_cli/cli/: " + ", ".join(long)


def test_long_modules_say_why() -> None:
    unexplained = []
    for path in sorted(PACKAGE.rglob("*.py")):
        n = len(path.read_text(encoding="utf-8").splitlines())
        docstring = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        if n > 600 and "This module is long because" not in docstring:
            unexplained.append(f"{path.relative_to(ROOT)} ({n} lines)")
    assert not unexplained, "modules over 600 lines without a reason: " + ", ".join(unexplained)
