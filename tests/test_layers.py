"""The declared layer order of ``docs/architecture.md``, checked on every import of the package.

Every ``import`` and ``from ... import`` of ``src/fluorotrack`` (at module level or inside a
function, read with :mod:`ast`, nothing imported) must go to the same layer or to a lower
one; peer layers do not import each other; the module import graph has no cycle. The checker
itself is tested on synthetic package trees with a planted upward import and a planted cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import fluorotrack

#: The declared order, lowest first; the layers of one tuple are peers (neither imports the
#: other). ``errors``, ``data`` and the package's ``__init__`` are the base every layer uses.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("", "errors", "data"),
    ("geometry",),
    ("imaging",),
    ("models",),
    ("io",),
    ("registration",),
    ("tracking", "calibration", "evaluation", "simulate", "initialization"),
    ("report",),
    ("pipeline",),
    ("viewer",),
    ("cli",),
)

#: Imports forbidden beyond the order: the simulator must not share registration's renderer.
FORBIDDEN: tuple[tuple[str, str], ...] = (("simulate", "registration"),)


def module_name(root: Path, path: Path) -> str:
    """Dotted name of a source file below the package folder ``root``."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _import_nodes(tree: ast.AST, load_time_only: bool) -> list[ast.AST]:
    """Import statements of a module: all, or only those run when it loads (not in a def)."""
    if not load_time_only:
        return [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]
    out, todo = [], [tree]
    while todo:
        node = todo.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                out.append(child)
            todo.append(child)
    return out


def imports_of(root: Path, path: Path, *, load_time_only: bool = False) -> set[str]:
    """Modules of the package (by dotted name) that the file ``path`` imports.

    Every import anywhere in the file, or with ``load_time_only`` those that run when the
    module loads (imports inside functions left out).
    """
    package = root.name
    name = module_name(root, path)
    here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    modules = {module_name(root, p) for p in root.rglob("*.py")}
    found: set[str] = set()
    tree = ast.parse(path.read_bytes(), filename=str(path))
    for node in _import_nodes(tree, load_time_only):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(here[: len(here) - node.level + 1] + [node.module or ""])
                base = base.rstrip(".")
            else:
                base = node.module or ""
            # ``from fluorotrack import cli`` imports the module fluorotrack.cli; ``from
            # fluorotrack.io.trial import load_trial`` the module fluorotrack.io.trial.
            subs = {f"{base}.{a.name}" for a in node.names} & modules
            found.update(subs or {base})
    out = set()
    for imp in found:
        if imp != package and not imp.startswith(package + "."):
            continue
        while imp not in modules and "." in imp:
            imp = imp.rpartition(".")[0]
        if imp in modules and imp != name:
            out.add(imp)
    return out


def layer_of(module: str) -> str:
    """Layer name of a dotted module name: its first folder (``""`` for the package itself)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _rank(layer: str) -> int:
    for i, group in enumerate(LAYERS):
        if layer in group:
            return i
    raise KeyError(layer)


def check_layers(root: Path) -> list[str]:
    """Return one line per import against the order (or of a module in no layer) under ``root``."""
    problems = []
    for path in sorted(root.rglob("*.py")):
        src = module_name(root, path)
        a = layer_of(src)
        try:
            ra = _rank(a)
        except KeyError:
            problems.append(f"{src}: in no declared layer ({a!r})")
            continue
        for dst in sorted(imports_of(root, path)):
            b = layer_of(dst)
            if a == b:
                continue
            rb = _rank(b) if any(b in g for g in LAYERS) else None
            if rb is None or rb > ra or (rb == ra and ra > 0) or (a, b) in FORBIDDEN:
                problems.append(f"{src} imports {dst}: layer {a or root.name} may not import "
                                f"{b or root.name}")
    return problems


def find_cycle(root: Path) -> list[str]:
    """Return one import cycle among the modules under ``root`` (empty list when none).

    The graph is that of the imports run when a module loads: an import inside a function
    (done late, on purpose, for speed or optional dependencies) still obeys the layer order
    but does not make a cycle at import time.
    """
    graph = {module_name(root, p): imports_of(root, p, load_time_only=True)
             for p in sorted(root.rglob("*.py"))}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt.startswith(node + "."):  # a package importing its own submodule
                continue
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        stack.pop()
        return []

    for node in graph:
        if node not in state and (cycle := visit(node)):
            return cycle
    return []


PACKAGE_ROOT = Path(fluorotrack.__file__).resolve().parent


def test_every_import_follows_the_declared_layer_order() -> None:
    assert check_layers(PACKAGE_ROOT) == []


def test_no_import_cycle() -> None:
    assert find_cycle(PACKAGE_ROOT) == []


def test_architecture_page_declares_the_same_order() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
    order = " < ".join(", ".join(g) for g in LAYERS[1:])
    assert order in doc


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "fluorotrack"
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


CLEAN = {
    "__init__.py": "",
    "errors.py": "",
    "geometry/__init__.py": "",
    "geometry/camera.py": "from fluorotrack.errors import InputError\n",
    "models/__init__.py": "",
    "models/bone.py": "from fluorotrack.geometry.camera import Camera\n",
    "io/__init__.py": "",
    "io/meshes.py": "from ..models import bone\nfrom . import trial\n",
    "io/trial.py": "",
    "cli/__init__.py": "",
    "cli/run.py": "def f():\n    from fluorotrack.io.meshes import read_mesh\n",
}


def test_checker_passes_a_clean_tree(tmp_path: Path) -> None:
    root = _tree(tmp_path, CLEAN)
    assert check_layers(root) == []
    assert find_cycle(root) == []


@pytest.mark.parametrize("planted", [
    ("models/bone.py", "import fluorotrack.io.meshes\n"),  # models must not import io
    ("models/bone.py", "from fluorotrack import io\n"),
    ("geometry/camera.py", "def f():\n    from ..cli.run import f\n"),  # lazy and relative
    ("io/trial.py", "from fluorotrack.cli import run\n"),
])
def test_checker_fails_on_a_planted_upward_import(tmp_path: Path, planted) -> None:
    rel, text = planted
    root = _tree(tmp_path, {**CLEAN, rel: text})
    problems = check_layers(root)
    assert len(problems) == 1
    assert "may not import" in problems[0]


def test_checker_fails_on_peer_and_forbidden_imports(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "registration/__init__.py": "",
                            "simulate/__init__.py": "from fluorotrack import registration\n",
                            "tracking/__init__.py": "import fluorotrack.simulate\n"})
    assert len(check_layers(root)) == 2


def test_checker_fails_on_a_module_outside_every_layer(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "demo.py": ""})
    assert check_layers(root) == ["fluorotrack.demo: in no declared layer ('demo')"]


def test_cycle_finder_fails_on_a_planted_cycle(tmp_path: Path) -> None:
    lazy = {**CLEAN, "io/trial.py": "def f():\n    from . import meshes\n"}
    assert find_cycle(_tree(tmp_path / "lazy", lazy)) == []  # resolved when f runs
    root = _tree(tmp_path / "eager", {**CLEAN, "io/trial.py": "from . import meshes\n"})
    assert check_layers(root) == []
    cycle = find_cycle(root)
    assert cycle[0] == cycle[-1]
    assert set(cycle) == {"fluorotrack.io.meshes", "fluorotrack.io.trial"}


def test_io_reads_files_and_computes_no_anatomical_frame() -> None:
    # models never reads files through io; io.meshes builds models objects and leaves
    # the frame computation (models.anatomy) to models.
    meshes = PACKAGE_ROOT / "io" / "meshes.py"
    assert "fluorotrack.models.anatomy" not in imports_of(PACKAGE_ROOT, meshes)
    for path in (PACKAGE_ROOT / "models").rglob("*.py"):
        assert not {m for m in imports_of(PACKAGE_ROOT, path) if layer_of(m) == "io"}, path
