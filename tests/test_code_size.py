"""The size rules of the code (issue 18): no function over 80 lines without a reason, no
source file over 600 lines.

A function's length is counted from its ``def`` line to its last line, less its docstring
(documentation is not code; a numpydoc docstring of a public function is often 40 lines).
Nested functions and methods count on their own, and their lines count in the function
around them too. A function may be longer when its docstring gives the reason in a line
starting ``Long because:``. Files: every ``.py`` file of ``src``, ``tests`` and
``benchmarks`` (read with :mod:`ast`, nothing imported). The checkers are themselves
tested on planted files.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

#: Longest function body without a reason, lines.
MAX_FUNCTION_LINES = 80

#: Longest source file, lines.
MAX_FILE_LINES = 600

#: A docstring line that starts with this gives the reason a function is longer.
REASON = "Long because:"

REPO = Path(__file__).resolve().parents[1]
CODE_FOLDERS = ("src", "tests", "benchmarks")


def function_length(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function from its ``def`` to its end, less its docstring's lines."""
    n = node.end_lineno - node.lineno + 1
    first = node.body[0]
    if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
            and isinstance(first.value.value, str)):
        n -= first.end_lineno - first.lineno + 1
    return n


def has_reason(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """True when the function's docstring has a line starting ``Long because:``."""
    doc = ast.get_docstring(node) or ""
    return any(line.strip().startswith(REASON) and line.strip() != REASON
               for line in doc.splitlines())


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``file:line name (N lines)`` of each function of ``path`` over ``limit`` without a reason."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    functions = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    for node in sorted(functions, key=lambda n: n.lineno):
        n = function_length(node)
        if n > limit and not has_reason(node):
            out.append(f"{path}:{node.lineno} {node.name} ({n} lines; split it, or say why "
                       f"in a docstring line starting {REASON!r})")
    return out


def long_files(paths: list[Path], limit: int = MAX_FILE_LINES) -> list[str]:
    """``file (N lines)`` of each file over ``limit`` lines."""
    out = []
    for path in paths:
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            out.append(f"{path} ({n} lines)")
    return out


def code_files(root: Path = REPO) -> list[Path]:
    """Every ``.py`` file of the code folders."""
    return sorted(p for folder in CODE_FOLDERS for p in (root / folder).rglob("*.py")
                  if ".egg-info" not in str(p))


def test_no_function_over_80_lines_without_a_reason() -> None:
    files = code_files()
    assert len(files) > 100  # the package, its tests and benchmarks were found
    assert [problem for path in files for problem in long_functions(path)] == []


def test_no_source_file_over_600_lines() -> None:
    assert long_files(code_files()) == []


def _function(name: str, body_lines: int, doc: str | None = None, indent: str = "") -> str:
    head = f"{indent}def {name}(x):\n"
    if doc is not None:
        head += f'{indent}    """{doc}\n\n{indent}    More text.\n{indent}    """\n'
    return head + "".join(f"{indent}    x = x + {i}\n" for i in range(body_lines - 1))


@pytest.mark.parametrize("body", [80, 81])
def test_checker_counts_the_body_not_the_docstring(tmp_path: Path, body: int) -> None:
    path = tmp_path / "planted.py"
    path.write_text(_function("f", body, doc="A long docstring.\n" + "    line\n" * 60))
    problems = long_functions(path)
    assert problems == ([] if body == 80 else [
        f"{path}:1 f (81 lines; split it, or say why in a docstring line starting "
        "'Long because:')"])


def test_checker_fails_on_a_planted_long_function(tmp_path: Path) -> None:
    path = tmp_path / "planted.py"
    path.write_text("class A:\n" + _function("method", 90, doc="Short.", indent="    ")
                    + _function("short", 10) + _function("undocumented", 85))
    problems = long_functions(path)
    assert [p.split(" ")[1] for p in problems] == ["method", "undocumented"]
    assert all(str(path) in p for p in problems)


def test_checker_accepts_a_reason_and_only_a_real_one(tmp_path: Path) -> None:
    path = tmp_path / "planted.py"
    path.write_text(_function("reasoned", 120, doc="Do it.\n\n    Long because: one flat table.")
                    + _function("empty_reason", 120, doc="Do it.\n\n    Long because:")
                    + _function("in_a_comment", 120).replace("    x = x + 0\n",
                                                             "    # Long because: no\n", 1))
    assert [p.split(" ")[1] for p in long_functions(path)] == ["empty_reason", "in_a_comment"]


def test_file_checker_fails_on_a_planted_long_file(tmp_path: Path) -> None:
    short, long = tmp_path / "short.py", tmp_path / "long.py"
    short.write_text("x = 1\n" * 600)
    long.write_text("x = 1\n" * 601)
    assert long_files([short, long]) == [f"{long} (601 lines)"]
