"""The package's shape: what pyproject.toml ships is what app/ holds, under the name legcap."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

from conftest import ROOT
from legcap import bundled


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_subpackage_of_app_is_shipped():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    on_disk = {
        "legcap" + ".".join(("", *p.parent.relative_to(ROOT / "app").parts))
        for p in (ROOT / "app").rglob("__init__.py")
    }
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
    assert listed - on_disk == {"legcap.recordings", "legcap.static_configs"}


def test_bundled_data_is_found_through_the_package():
    assert bundled.default_config_path().is_file()
    for name in bundled.RECORDINGS:
        folder = bundled.recording(name)
        assert (folder / "session.yaml").is_file() and (folder / "README.md").is_file()
    assert bundled.DEMO_SESSION == bundled.recording("sim_pedalling_60s")


def test_no_import_cycle_between_the_packages_modules():
    """Module-level imports inside legcap form no cycle (imports inside functions are lazy by
    intent and may point anywhere)."""
    graph: dict[str, set[str]] = {}
    for path in (ROOT / "app").rglob("*.py"):
        rel = path.relative_to(ROOT / "app").with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        name = ".".join(["legcap", *parts])
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.If):  # `if TYPE_CHECKING:` blocks are not run
                continue
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                deps.add(base)
                deps |= {f"{base}.{a.name}" for a in node.names}
        graph[name] = {d for d in deps if d.startswith("legcap")}
    modules = set(graph)
    edges = {m: {d for d in ds if d in modules and d != m} for m, ds in graph.items()}
    # a module importing `legcap.x` also runs legcap.x's package __init__; those are trivial here
    done: set[str] = set()
    stack: list[str] = []

    def visit(m: str) -> None:
        if m in stack:
            cycle = [*stack[stack.index(m) :], m]
            raise AssertionError("import cycle: " + " → ".join(cycle))
        if m in done:
            return
        stack.append(m)
        for d in sorted(edges[m]):
            visit(d)
        stack.pop()
        done.add(m)

    for m in sorted(modules):
        visit(m)


def test_no_module_over_800_lines_and_no_function_over_120():
    too_long = []
    for path in sorted((ROOT / "app").rglob("*.py")):
        text = path.read_text()
        rel = path.relative_to(ROOT)
        if text.count("\n") > 800:
            too_long.append(f"{rel}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > 120:
                    too_long.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    assert not too_long, "\n".join(too_long)


def test_docstrings_point_only_at_files_in_the_repository():
    import re

    pointer = re.compile(
        r"\b((?:docs|app|tests|bench|static_configs|recordings)/[\w./-]+\.(?:md|py|yaml))"
    )
    # a bare reference file name from outside the repository (the project's shared notes)
    outside = re.compile(r"\b(\w+_notes\.md|xsens_dot_ble_and_csv\.md|seed_paper\w*\.txt)\b")
    dangling = []
    for path in sorted((ROOT / "app").rglob("*.py")):
        text = path.read_text()
        if "../shared" in text or outside.search(text):
            dangling.append(f"{path.relative_to(ROOT)}: points outside the repository")
        for m in pointer.finditer(text):
            if not (ROOT / m.group(1)).exists():
                dangling.append(f"{path.relative_to(ROOT)}: {m.group(1)} does not exist")
    assert not dangling, "\n".join(dangling)


def test_the_package_data_list_names_existing_files():
    data = _pyproject()["tool"]["setuptools"]["package-data"]["legcap.recordings"]
    for pattern in data:
        assert list(Path(ROOT / "recordings").glob(pattern)), f"{pattern} matches nothing"


def test_the_live_path_never_imports_the_emulation():
    """The emulated DOTs are a try-it-without-hardware feature, not part of the real live path."""
    import subprocess
    import sys

    code = (
        "import sys, legcap.ble.acquisition, legcap.pipeline, legcap.runner;"
        "print(sorted(m for m in sys.modules if m.startswith('legcap.emulation')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
