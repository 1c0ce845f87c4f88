"""The layout as a checked property: no import cycle among npss's modules, and every reference
from a docstring into docs/ points at a section that exists."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Source folder -> the package name it is installed as.
SOURCES = {"npss": "npss", "tasks": "npss.tasks", "cli": "npss.cli"}


def _modules() -> dict[str, Path]:
    modules = {}
    for folder, package in SOURCES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """npss modules imported anywhere in the file (functions included; TYPE_CHECKING blocks,
    which never run, excluded)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def visit(node: ast.AST) -> None:
        if _is_type_checking(node):
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return {m for m in found if m in known and m != name}


def test_no_import_cycle_among_the_packages_modules() -> None:
    modules = _modules()
    graph = {name: _imports(path, name, set(modules)) for name, path in modules.items()}
    assert len(graph) > 30 and graph["npss.learners.memory"]  # the walk found the code
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces -> '-'."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(doc: Path) -> set[str]:
    """The heading slugs of ``doc`` and its explicit anchors (<a id="sec-6.3"></a>)."""
    text = doc.read_text(encoding="utf-8")
    return ({slug(line.lstrip("#")) for line in text.splitlines() if line.startswith("#")}
            | set(re.findall(r'<a id="([^"]+)"></a>', text)))


REFERENCE = re.compile(r"docs/([\w\-]+\.md)(?:#([\w\-.]*\w))?")


def test_every_docs_reference_points_at_an_existing_section() -> None:
    references = []
    for path in [*_modules().values(), *sorted((ROOT / "tests").glob("*.py"))]:
        for match in REFERENCE.finditer(path.read_text(encoding="utf-8")):
            references.append((path.relative_to(ROOT), match.group(1), match.group(2)))
    assert len(references) > 20  # the code does cite the docs
    for where, doc, anchor in references:
        target = ROOT / "docs" / doc
        assert target.is_file(), f"{where}: docs/{doc} does not exist"
        if anchor:
            assert anchor in anchors(target), f"{where}: no section #{anchor} in docs/{doc}"


def test_no_reference_to_documents_outside_the_repository() -> None:
    pattern = re.compile(r"spec (algorithms|tasks|engineering)|spec(?:'s)? Sec\.|shared/"
                         + "|/wo" + "rk/")
    for path in _modules().values():
        text = path.read_text(encoding="utf-8")
        assert not pattern.search(text), f"{path.relative_to(ROOT)}: {pattern.search(text)[0]}"


def test_every_log_column_is_documented() -> None:
    """Every column that ``columns()`` builds for a task x learner pair is named in the first
    cell of a table of docs/logs.md#sec-2; task details as the pattern forms ``<detail>_mean`` /
    ``eval_<detail>_mean`` plus a (task, detail) row of the detail table, the per-dimension GP
    lengthscales as ``gp_lengthscale_<i>``."""
    import npss
    from npss.experiment.config import RunConfig
    from npss.experiment.trial import columns
    from npss.registry import task_class

    text = (ROOT / "docs" / "logs.md").read_text(encoding="utf-8")
    section = text[text.index('<a id="sec-2"></a>') : text.index('<a id="sec-3"></a>')]
    names: set[str] = set()
    pairs: set[tuple[str, str]] = set()
    for line in section.splitlines():
        if not line.startswith("|") or set(line) <= set("|-: "):
            continue  # not a table row, or a header separator
        cells = [re.findall(r"`([^`]+)`", cell) for cell in line.strip().strip("|").split("|")]
        names.update(cells[0])
        pairs.update((a, b) for a in cells[0] for b in (cells[1] if len(cells) > 1 else []))
    assert {"trial", "sample_jitter"} <= names  # the parse found the tables

    # npss's own tasks (other tests register test-only plugin tasks, which are not npss's)
    tasks = {task: task_class(task) for task, target in npss.TASKS.items()
             if target.startswith("npss.tasks.")}
    assert {"hole", "cartpole", "quadratic"} <= set(tasks)
    missing = set()
    for task, cls in tasks.items():
        details = {f"{prefix}{d}_mean": (f"{prefix}<detail>_mean", d)
                   for d in cls.detail_names for prefix in ("", "eval_")}
        for learner in npss.LEARNERS:
            for column in columns(RunConfig(task=task, learner=learner)):
                if column in details:
                    form, detail = details[column]
                    if form not in names or (task, detail) not in pairs:
                        missing.add(f"{task}: {column} (detail `{detail}`)")
                elif re.fullmatch(r"gp_lengthscale_\d+", column):
                    if "gp_lengthscale_<i>" not in names:
                        missing.add(f"{learner}: {column} (as `gp_lengthscale_<i>`)")
                elif column not in names:
                    missing.add(f"{task} x {learner}: {column}")
    assert not missing, f"log columns not documented in docs/logs.md#sec-2: {sorted(missing)}"


def _tracked_files() -> list[Path]:
    """The repository's files: git's list in a clone, else every file outside ignored folders."""
    import subprocess

    try:
        names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.split()
        return [ROOT / name for name in names]
    except (OSError, subprocess.CalledProcessError):
        ignored = {".git", "__pycache__", ".pytest_cache", ".hypothesis", ".ruff_cache", "runs",
                   "sweeps", "multirun", "outputs"}
        return [p for p in ROOT.rglob("*") if p.is_file() and not ignored & set(p.parts)]


def test_no_absolute_paths_in_the_repository() -> None:
    """A fresh clone lives anywhere: no tracked text file names a machine's folders."""
    pattern = re.compile("(?<![\\w.~])/" + "(?:work|root|home|Users)/")
    offenders = []
    for path in _tracked_files():
        if path.suffix in (".png", ".pdf") or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        if pattern.search(text):
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, f"absolute paths in {offenders}"
