"""The package's import structure: every module imports on its own, and no two trialstats
modules import each other, directly or through others (the data flows one way;
``docs/architecture.md``)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "trialstats"


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if parts[-1] != "__main__":
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(name: str, path: Path) -> set[str]:
    """The trialstats modules ``name`` imports anywhere (module level or inside functions),
    except under ``if TYPE_CHECKING:``, which never runs."""
    found: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:  # `from trialstats import figures`: the submodule
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in MODULES else base)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return {m for m in found if m in MODULES and m != name}


def find_cycles(graph: dict[str, set[str]]) -> list[str]:
    """Every back edge of a depth-first walk, as the cycle it closes (``a -> b -> a``)."""
    cycles = []
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def walk(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*stack[stack.index(nxt):], nxt]))
            elif nxt not in state:
                walk(nxt)
        stack.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            walk(name)
    return cycles


def test_no_import_cycles_among_trialstats_modules() -> None:
    graph = {name: _imports(name, path) for name, path in MODULES.items()}
    cycles = find_cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(cycles)


def test_find_cycles_finds_a_cycle_through_three_modules() -> None:
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a -> b -> c -> a"]
    assert find_cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []


def test_the_cycle_check_sees_function_level_imports(tmp_path: Path) -> None:
    # the check must not be blind to imports inside functions (how cycles get papered over)
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from trialstats.pipeline import analyze\n"
                    "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                    "    from trialstats.table import metrics_table\n")
    assert _imports("trialstats.fake", path) == {"trialstats.pipeline"}


def test_every_module_imports_on_its_own_in_a_fresh_interpreter() -> None:
    # one interpreter, but every trialstats module is dropped from sys.modules before the next
    # is imported, so each import runs the module's imports from scratch (a cycle or a missing
    # import shows up as the ImportError it would be for a user importing that module first)
    code = (
        "import importlib, sys\n"
        f"names = {sorted(MODULES)!r}\n"
        "bad = []\n"
        "for name in names:\n"
        "    for m in [m for m in sys.modules if m.split('.')[0] == 'trialstats']:\n"
        "        del sys.modules[m]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        bad.append(f'{name}: {type(exc).__name__}: {exc}')\n"
        "print('\\n'.join(bad))\n"
        "sys.exit(1 if bad else 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_importing_trialstats_does_not_import_matplotlib_or_switch_its_backend() -> None:
    code = ("import sys, trialstats, trialstats.cli\n"
            "trialstats.cli.build_parser()\n"
            "print('matplotlib' in sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    assert proc.stdout.strip() == "False"


def test_the_pipeline_imports_its_later_stages_only_when_it_runs() -> None:
    """``import trialstats.pipeline`` costs no pandas, scipy.stats, matplotlib or Typst
    (``analyze`` imports them while its metrics workers read); the statistics alone do not
    bring the figures (simulate-sweep's workers run them); the names are there on use."""
    code = ("import sys\n"
            "import trialstats.pipeline as P\n"
            "heavy = ('pandas', 'scipy.stats', 'matplotlib', 'typst')\n"
            "print(any(m in sys.modules for m in heavy))\n"
            "P._later('run_analysis')\n"
            "print('matplotlib' in sys.modules, 'scipy.stats' in sys.modules)\n"
            "print(P.render_pdf.__module__, P.FigureDrawer.__module__)\n"
            "print(all(m in sys.modules for m in heavy[:3]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    assert proc.stdout.split() == ["False", "False", "True", "trialstats.report.render",
                                   "trialstats.figures.report", "True"]
