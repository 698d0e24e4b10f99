"""The source tree's layout against issue 31's limits: file reading only (no jax, no bcjax import).

- bcjax/ has at most MAX_TOP_LEVEL modules and packages;
- no import cycles between bcjax modules;
- no module over MAX_CODE_LINES code lines (docstrings and comments not counted);
- no measured figures or device names in bcjax/'s comments, docstrings and help texts (they go stale:
  figures live in the tables ``python -m bcjax.bench`` writes), bar bcjax/bench's table of published
  hardware peaks;
- bench/ holds only what ``python -m bcjax.bench`` writes: its markdown tables and scaling plots;
- experiments/ holds one script and one result table per study, with no lettered variants.
"""

from __future__ import annotations

import ast
import functools
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "bcjax"

#: Issue 31's limits.
MAX_TOP_LEVEL = 12
MAX_CODE_LINES = 400


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def _sources() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


@functools.cache
def _read(p: Path) -> tuple[str, ast.Module]:
    """A file's text and syntax tree, read once for all the tests."""
    src = p.read_text()
    return src, ast.parse(src, str(p))


def _module_name(p: Path) -> str:
    parts = list(p.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _docstring_nodes(tree: ast.AST) -> list[ast.Expr]:
    """The docstrings of a module, its classes and functions, and attribute docstrings (a string
    statement right after an assignment in a class or module body, as dataclass fields carry)."""
    out = []
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if not isinstance(body, list):
            continue
        for i, stmt in enumerate(body):
            if not (
                isinstance(stmt, ast.Expr)
                and isinstance(stmt.value, ast.Constant)
                and isinstance(stmt.value.value, str)
            ):
                continue
            first = i == 0 and isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            after_assign = i > 0 and isinstance(body[i - 1], (ast.Assign, ast.AnnAssign))
            if first or after_assign:
                out.append(stmt)
    return out


# ---------------------------------------------------------------- top-level entries


def test_top_level_entries():
    """bcjax/ holds at most MAX_TOP_LEVEL modules and packages (__init__.py counted, __pycache__ not)."""
    entries = sorted(
        p.name
        for p in PKG.iterdir()
        if (p.is_file() and p.suffix == ".py") or (p.is_dir() and (p / "__init__.py").exists())
    )
    assert len(entries) <= MAX_TOP_LEVEL, (
        f"bcjax/ has {len(entries)} top-level modules and packages (at most {MAX_TOP_LEVEL}): {entries}"
    )


# ---------------------------------------------------------------- import cycles


def _under_type_checking(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (never run, so no edge)."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                skip.update(id(n) for n in ast.walk(sub))
    return skip


def _import_graph() -> dict[str, set[str]]:
    """bcjax module file -> the bcjax module files it imports (at any depth: in functions too).

    ``from bcjax.a import b`` goes to bcjax/a/b.py where that is a module, else to bcjax/a/__init__.py
    (a name it defines or re-exports); ``import bcjax.a.b`` and ``from bcjax.a.b import x`` go to
    bcjax/a/b.py. So a package __init__ that re-exports its submodules has edges to them. Imports by
    string (importlib.import_module in a lazy ``__getattr__``) run only when a name is used: not counted.
    """
    files = {_module_name(p): p for p in _sources()}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        tree = _read(path)[1]
        skip = _under_type_checking(tree)
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                for a in node.names:
                    name = a.name
                    while name and name not in files:  # `import bcjax.a.b.Name`-style remainders
                        name = name.rpartition(".")[0]
                    if name.startswith("bcjax"):
                        targets.add(name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                if not (src == "bcjax" or src.startswith("bcjax.")):
                    continue
                for a in node.names:
                    sub = f"{src}.{a.name}"
                    if sub in files:
                        targets.add(sub)
                    elif src in files:
                        targets.add(src)
        graph[_rel(path)] = {_rel(files[t]) for t in targets if t != mod}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a list of files, the first repeated at the end) per strongly connected component."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def connect(v):  # Tarjan, recursive: the graph is a few dozen modules deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(set(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    cycles = []
    for comp in comps:  # the shortest way back to the component's first file, by breadth-first search
        start = min(comp)
        prev, frontier = {start: None}, [start]
        while frontier and start not in [w for v in frontier for w in graph[v]]:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
            frontier = nxt
        last = next(v for v in frontier if start in graph[v])
        path = [last]
        while prev[path[-1]] is not None:
            path.append(prev[path[-1]])
        cycles.append(path[::-1] + [start])
    return cycles


def test_import_graph_resolves_known_edges():
    """The graph has the edges the layout is built on (a check of the resolver itself)."""
    graph = _import_graph()
    assert (
        "bcjax/robot/chain.py" in graph["bcjax/robot/kinematics.py"]
        or "bcjax/robot/chain.py" in graph["bcjax/robot/__init__.py"]
    )
    assert graph["bcjax/robot/__init__.py"], "bcjax/robot/__init__.py re-exports its submodules: edges expected"
    assert not graph["bcjax/__init__.py"] - {
        "bcjax/_util/errors.py",
        "bcjax/_util/xla.py",
        "bcjax/_util/versions.py",
        "bcjax/_util/__init__.py",
    }, "bcjax/__init__.py imports more than the lazy loader's helpers: " + str(sorted(graph["bcjax/__init__.py"]))


def test_cycles_found_in_a_planted_graph():
    """_cycles reports a planted cycle as its files, and none in a tree."""
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    """No import cycles between bcjax modules (imports in functions included)."""
    cycles = _cycles(_import_graph())
    assert not cycles, "import cycles between bcjax modules:\n" + "\n".join(" -> ".join(c) for c in cycles)


# ---------------------------------------------------------------- module size


def code_lines(src: str) -> int:
    """Lines holding a token other than comments, newlines and indentation, less docstring lines."""
    doc = set()
    for d in _docstring_nodes(ast.parse(src)):
        doc.update(range(d.lineno, d.end_lineno + 1))
    skip = (
        tokenize.COMMENT,
        tokenize.NL,
        tokenize.NEWLINE,
        tokenize.INDENT,
        tokenize.DEDENT,
        tokenize.ENCODING,
        tokenize.ENDMARKER,
    )
    lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type not in skip:
            lines.update(ln for ln in range(tok.start[0], tok.end[0] + 1) if ln not in doc)
    return len(lines)


def test_code_lines_counts_code_only():
    """code_lines counts code, not docstrings, comments or blank lines."""
    src = '"""Doc\n\nmore."""\n\n# c\ndef f(a,\n      b):\n    """Doc."""\n    return (a +  # c\n            b)\n'
    assert code_lines(src) == 4


def test_module_sizes():
    """No bcjax module over MAX_CODE_LINES code lines (docstrings and comments not counted)."""
    big = sorted((n, _rel(p)) for p in _sources() if (n := code_lines(_read(p)[0])) > MAX_CODE_LINES)
    assert not big, f"modules over {MAX_CODE_LINES} code lines: " + ", ".join(f"{p} ({n})" for n, p in big)


# ---------------------------------------------------------------- figures and device names


#: Device names: a comment that names one is (almost always) quoting a figure measured there.
DEVICE = re.compile(
    r"\b(H100|H200|A100|A10G|V100|L40S?|B200|GB200|GH200|RTX ?\d{3,4}|TPU ?v\d|HBM\d?e?)\b"
    r"|\b\d+-core\b|\bthis project's (CPU|GPU|host|machine)",
    re.I,
)
#: Measured figures: rates, speed ratios, timings compared or per unit of work, saved shares.
FIGURE = re.compile(
    "|".join(
        [
            r"\b\d[\d.,]*\s?[kMG]?\s?(solves|poses|steps|epochs|model-epochs|samples|rollouts|targets|calls)/s\b",
            r"\b\d[\d.,]*\s?[kMG]\b[^.;:]{0,40}/s\b",
            r"\b\d[\d.]*(\s?-\s?\d[\d.]*)?\s?[xX×]\s+(faster|slower|quicker|speed-?up|the speed)",
            r"\b(faster|slower|speed-?up)\s+(by|of)\s+\d",
            r"\b\d[\d.]*\s?(ms|us|µs|ns|s)\s+(an?|per)\s+(epoch|step|call|solve|iteration|model|chunk|phase|batch)\b",
            r"\b\d[\d.]*\s?(ms|us|µs|ns|s|min)\s+(against|instead of|vs\.?|versus)\s+\d",
            r"\b\d[\d.]*\s?(ms|us|µs|s|min)\b[^.;]{0,40}?\b(against|instead of|versus|vs)\s+\d",
            r"\b\d[\d.]*\s?(ms|us|µs|s|[kMG])?\s?->\s?\d[\d.]*\s?(ms|us|µs|s|[kMG])\b",  # before -> after
            r"\b(took|takes|ran in|runs in|costs?)\s+(about\s+|~)?\d[\d.]*\s?(ms|us|µs|ns|s|min)\b",
            r"\b\d[\d.]*\s?(us|µs|ns)\b",
            r"\b\d[\d.]*\s?%\s+(of (a|the) (step|epoch|time|run)|faster|slower|saved)",
            r"\bmeasured\s*(:|at|on)\s*\d",
            r"\b\w+_(h100|h200|a100)\w*\.json\b",
        ]
    )
)  # case-sensitive: "1 m/s" is a unit, "1M .../s" a rate

#: (file, name) pairs whose comments and docstrings may name devices: bcjax/bench's table of published
#: hardware peaks (vendor figures, not measurements), and the device-kind-to-file-name helper.
ALLOWED = {
    ("bcjax/bench/report.py", "BANDWIDTH"),
    ("bcjax/bench/report.py", "PEAK_FP32"),
    ("bcjax/bench/report.py", "device_name"),
}


def _prose(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, text, owner) of every comment, docstring and help= string of a file; ``owner`` is the
    top-level name a comment or docstring belongs to (the assignment or def it documents), else None."""
    src, tree = _read(path)
    owners: dict[int, str] = {}
    lines = src.splitlines()
    body = tree.body
    for i, node in enumerate(body):
        names = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names = [node.name]
        elif isinstance(node, ast.Assign):
            names = [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names = [node.target.id]
        if names:
            # the node itself, and the `#:` comment block right above it
            first = min([node.lineno] + [d.lineno for d in getattr(node, "decorator_list", [])])
            prev_end = body[i - 1].end_lineno if i else 0
            for ln in range(prev_end + 1, node.end_lineno + 1):
                if ln >= first or lines[ln - 1].lstrip().startswith("#"):
                    owners[ln] = names[0]
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string, owners.get(tok.start[0])))
    for d in _docstring_nodes(tree):
        for k, line in enumerate(d.value.value.splitlines()):
            out.append((d.lineno + k, line, owners.get(d.lineno)))
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.keyword)
            and node.arg == "help"
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            out.append((node.value.lineno, node.value.value, owners.get(node.value.lineno)))
    return sorted(out)


def stale_figures(paths) -> list[str]:
    """'file:line: text' for every comment, docstring or help text that names a device or quotes a
    measured figure, outside ALLOWED."""
    found = []
    for p in paths:
        rel = _rel(p)
        for ln, text, owner in _prose(p):
            if (rel, owner) in ALLOWED:
                continue
            if DEVICE.search(text) or FIGURE.search(text):
                found.append(f"{rel}:{ln}: {text.strip()}")
    return found


def test_stale_figures_patterns():
    """The figure and device patterns catch issue 31's examples and pass facts that are not measurements."""
    caught = [
        "ik_jit 137M solves/s at that batch",
        "bcjax.fk 20x faster than batched 4x4 products",
        "70-90 us an epoch on an H100",
        "(ik_jit 1.4x and refine 1.25x faster at batch 10k)",
        "0.43 s at 'tf32x3', against 0.97 s and 0.73 s through XLA",
        "38.3M -> 424M forward steps/s",
        "On this project's 2-core CPU",
        "workspace targets have none: 27% of a step saved on a CPU",
        "out per joint (bench/gpu_probe_h100_4.json)",
        "took about 0.4 ms on the CPU",
        "100-500x slower and compile for minutes",
        "trace 8.2 -> 5.2 s, its gradient 22.9 -> 15.8 s",
        "batch 256, 115k -> 362k",
    ]
    passed = [
        "the model timestep, 2 ms",
        "Integral gain [1/s], finite and >= 0",
        "1 m/s^2 at 0.1 m/s",
        "Throughput vs batch size (1e3 upward by 10x)",
        "10% held out",
        "none: 10M and 50M on a GPU",
        "the measured hand position corrects the target",
        "at most 30,000 simulation steps",
        "two 7x7 Cholesky factorisations",
        "3 -> 64 -> 64 -> 64 -> 7, ReLU",
        "inputs 3 -> 16",
        "faster on large batches",
        "Look-ahead [s], 0.03 s default",
    ]
    for t in caught:
        assert DEVICE.search(t) or FIGURE.search(t), f"not caught: {t!r}"
    for t in passed:
        assert not (DEVICE.search(t) or FIGURE.search(t)), f"caught, but not a measurement: {t!r}"


def test_no_measured_figures_or_device_names():
    """No measured figures or device names in bcjax/'s comments, docstrings and help texts (figures go in
    the tables ``python -m bcjax.bench`` writes, bench/*.md), bar bcjax/bench's hardware-peak table."""
    found = stale_figures(_sources())
    assert not found, (
        "measured figures or device names in bcjax/ (say what the code does and why; "
        "point at `python -m bcjax.bench <target>` and bench/*.md for figures):\n" + "\n".join(found)
    )


# ---------------------------------------------------------------- bench/ and experiments/


#: The first line of every table bcjax.bench.report.to_markdown writes.
BENCH_HEADER = "# bcjax benchmarks: "


def test_bench_holds_generated_tables_only():
    """bench/ holds only what ``python -m bcjax.bench`` writes (bcjax/bench/report.py, scaling.py): markdown
    tables (``--markdown``, default bench/<device>.md) and scaling plots (scaling_<device>.png)."""
    bench = ROOT / "bench"
    if not bench.exists():
        return
    bad = []
    for p in sorted(bench.rglob("*")):
        if p.is_dir():
            if "__pycache__" not in p.parts:
                bad.append(f"{_rel(p)}/ (a folder: bcjax.bench writes none)")
        elif "__pycache__" in p.parts:
            continue
        elif p.suffix == ".md":
            if not p.read_text(errors="replace").startswith(BENCH_HEADER):
                bad.append(f"{_rel(p)} (not a table of bcjax.bench: no {BENCH_HEADER!r} header)")
        elif p.suffix == ".png":
            if not p.name.startswith("scaling_"):
                bad.append(f"{_rel(p)} (bcjax.bench writes only scaling_<device>.png plots)")
        else:
            bad.append(f"{_rel(p)} (bcjax.bench writes only .md tables and scaling_*.png plots)")
    assert not bad, "bench/ holds files that python -m bcjax.bench does not write:\n" + "\n".join(bad)


#: A lettered variant of a study's file: name_b.md, name_c.json, ...
LETTERED = re.compile(r"_[a-z]$")


def test_experiments_one_script_one_table():
    """experiments/: every script has its result table (<same name>.md), and no lettered variants."""
    exp = ROOT / "experiments"
    if not exp.exists():
        return
    bad = []
    for p in sorted(exp.iterdir()):
        if p.is_file() and LETTERED.search(p.stem):
            bad.append(f"{_rel(p)} (a lettered variant: one table per study, its runs as rows)")
        if p.suffix == ".py" and not p.with_suffix(".md").exists():
            bad.append(f"{_rel(p)} (no result table {p.with_suffix('.md').name})")
    assert not bad, "experiments/ breaks one script and one table per study:\n" + "\n".join(bad)
