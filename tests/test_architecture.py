"""The layer rules of docs/architecture.md §1, checked on the source.

The import graph is read from ``src/uuvpid`` with :mod:`ast` (nothing of the package is imported
to build it), so a violation is found even in a function that no other test calls. Every import
statement counts, also those inside functions: a lazy import still ties the two modules together.
"""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
DOCS = ROOT / "docs"
PACKAGE = "uuvpid"

# docs/architecture.md §1, top to bottom: a module may import its own layer and the ones above it.
# The package root (``uuvpid/__init__``) imports nothing of the package eagerly, so it is base.
LAYERS = (
    (
        "base",
        (
            "uuvpid",
            "uuvpid.constants",
            "uuvpid._jit",
            "uuvpid.fileio",
            "uuvpid.locks",
            "uuvpid.plotting",
            "uuvpid.rundir",
        ),
    ),
    ("physics", ("uuvpid.physics",)),
    ("control", ("uuvpid.control", "uuvpid.artifacts")),
    ("optimisers", ("uuvpid.learning.optim",)),
    ("configuration", ("uuvpid.config", "uuvpid.config_fields", "uuvpid.resolved")),
    ("learning", ("uuvpid.learning",)),
    ("study", ("uuvpid.study",)),
    ("interop", ("uuvpid.interop",)),
    ("front", ("uuvpid.cli", "uuvpid.commands", "uuvpid.__main__")),
)
LAYER_NAMES = [name for name, _ in LAYERS]


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


@dataclass(frozen=True)
class Edge:
    importer: str
    imported: str
    path: Path
    line: int
    names: tuple[str, ...] = ()  # names taken from ``imported`` (``from imported import names``)
    implicit: bool = False  # the __init__ of a package on the way to the module named

    @property
    def where(self) -> str:
        return f"{_rel(self.path)}:{self.line}"

    def __str__(self) -> str:
        return f"{self.where}: {self.importer} -> {self.imported}"


def module_files(src: Path = SRC, package: str = PACKAGE) -> dict[str, Path]:
    """{dotted module name: file} of every module of the package."""
    out = {}
    for path in sorted((src / package).rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(src).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def flat_names(src: Path = SRC, package: str = PACKAGE) -> dict[str, str]:
    """The ``MODULES`` table of the package root (flat legacy name -> layered home), read by ast."""
    tree = ast.parse((src / package / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "MODULES" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


def _resolve(name: str, modules: dict[str, Path], flat: dict[str, str], package: str) -> str | None:
    """The module a dotted name denotes: itself, or through a flat legacy name its home."""
    if name in modules:
        return name
    head, _, rest = name.partition(".")
    first, _, tail = rest.partition(".")
    if head == package and first in flat:
        home = f"{package}.{flat[first]}" + (f".{tail}" if tail else "")
        return home if home in modules else None
    return None


def import_graph(src: Path = SRC, package: str = PACKAGE) -> tuple[list[Edge], list[str]]:
    """Every import between modules of the package, and the package imports that resolve to no file.

    ``from .x import y`` is an edge to ``x.y`` if that is a module, else to ``x`` (y a name of x).
    Importing ``a.b.c`` also runs the ``__init__`` of ``a.b``: that is an edge too, unless the
    importer lives inside ``a.b`` (the package is then already being imported).
    """
    modules = module_files(src, package)
    flat = flat_names(src, package)
    edges: list[Edge] = []
    unresolved: list[str] = []

    def add(importer: str, path: Path, line: int, target: str, names: tuple[str, ...] = ()) -> None:
        resolved = _resolve(target, modules, flat, package)
        if resolved is None:
            unresolved.append(f"{_rel(path)}:{line}: {target}")
            return
        is_pkg = modules[importer].name == "__init__.py"
        own = importer if is_pkg else importer.rpartition(".")[0]
        parts = resolved.split(".")
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if parent != importer and not (own == parent or own.startswith(parent + ".")):
                edges.append(Edge(importer, parent, path, line, implicit=True))
        if resolved != importer:
            edges.append(Edge(importer, resolved, path, line, names))

    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name == package or alias.name.startswith(package + "."):
                        add(name, path, node.lineno, alias.name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name if is_pkg else name.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        base = base.rpartition(".")[0]
                    target = f"{base}.{node.module}" if node.module else base
                elif node.module and (node.module == package or node.module.startswith(package + ".")):
                    target = node.module
                else:
                    continue
                names = []
                for alias in node.names:
                    sub = _resolve(f"{target}.{alias.name}", modules, flat, package)
                    if sub is not None:  # a submodule, not a name of the module
                        add(name, path, node.lineno, sub)
                    else:
                        names.append(alias.name)
                if names or not node.names:
                    add(name, path, node.lineno, target, tuple(names))
    return edges, unresolved


def layer_of(module: str) -> int | None:
    for i, (_, names) in enumerate(LAYERS):
        if any(module == p or (p != PACKAGE and module.startswith(p + ".")) for p in names):
            return i
    return None


def import_cycles(edges: list[Edge]) -> list[list[Edge]]:
    """One cycle (as its edges) per strongly connected component of more than one module."""
    graph: dict[str, dict[str, Edge]] = {}
    for e in edges:
        graph.setdefault(e.importer, {}).setdefault(e.imported, e)
        graph.setdefault(e.imported, {})
    # Tarjan's strongly connected components, iterative (no recursion limit to think about)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def strongconnect(v: str) -> None:
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    components.append(comp)

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    cycles = []
    for comp in components:
        if len(comp) < 2:
            continue
        members = set(comp)
        start = min(comp)
        # breadth-first from start back to start inside the component: the shortest cycle through it
        prev: dict[str, Edge] = {}
        frontier, seen = [start], {start}
        found = None
        while frontier and found is None:
            nxt = []
            for u in frontier:
                for w, e in sorted(graph[u].items()):
                    if w == start:
                        found = e
                        break
                    if w in members and w not in seen:
                        seen.add(w)
                        prev[w] = e
                        nxt.append(w)
                if found:
                    break
            frontier = nxt
        path = [found]
        while path[-1].importer != start:
            path.append(prev[path[-1].importer])
        cycles.append(path[::-1])
    return cycles


# Upward imports made on purpose, each lazy (inside a function) and named with its reason
# (docs/architecture.md §1). Anything else upward is an error. There is none today: the result
# objects draw with a module of their own layer (control/closed_loop_plot, learning/train_plot),
# artifacts sits in the control layer, the optimisers below the configuration.
ALLOWED_UPWARD: dict[tuple[str, str], str] = {}


def upward_imports(edges: list[Edge]) -> list[str]:
    # implicit edges only for cycles: the module named in the statement is what a reader must fix
    return [
        f"{e} ({LAYER_NAMES[layer_of(e.importer)]} imports {LAYER_NAMES[layer_of(e.imported)]})"
        for e in edges
        if not e.implicit
        and None not in (layer_of(e.importer), layer_of(e.imported))
        and layer_of(e.imported) > layer_of(e.importer)
        and (e.importer, e.imported) not in ALLOWED_UPWARD
    ]


def private_imports_across_layers(edges: list[Edge]) -> list[str]:
    out = []
    for e in edges:
        private = [n for n in e.names if n.startswith("_") and not (n.startswith("__") and n.endswith("__"))]
        if private and layer_of(e.importer) != layer_of(e.imported):
            out.append(f"{e} imports {', '.join(private)}")
    return out


@pytest.fixture(scope="module")
def graph():
    return import_graph()


# ------------------------------------------------------------------ the checker itself can fail


def _fake_package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / "uuvpid" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def test_the_checks_find_violations_in_a_package_made_to_have_them(tmp_path):
    # without this, a parser that saw no edges would pass every check below
    src = _fake_package(
        tmp_path,
        {
            "__init__.py": 'MODULES = {"kin": "physics.kinematics"}\n',
            "constants.py": "def f():\n    from .physics import kinematics\n",  # base -> physics: upward
            "physics/__init__.py": "",
            "physics/kinematics.py": "from ..control.lyapunov import _gains\n",  # upward and private
            "control/__init__.py": "",
            "control/lyapunov.py": "import uuvpid.kin\nfrom uuvpid.constants import X\nfrom .nope import y\n",
        },
    )
    edges, unresolved = import_graph(src, "uuvpid")
    cycles = import_cycles(edges)
    assert len(cycles) == 1
    assert {e.importer for e in cycles[0]} == {
        "uuvpid.physics.kinematics",
        "uuvpid.control.lyapunov",
        "uuvpid.constants",
    }
    assert "uuvpid.control.lyapunov -> uuvpid.physics.kinematics" in " ".join(map(str, edges))  # via MODULES
    up = upward_imports(edges)
    assert any("uuvpid.constants -> uuvpid.physics.kinematics" in u for u in up), up
    assert any("uuvpid.physics.kinematics -> uuvpid.control.lyapunov" in u for u in up), up
    private = private_imports_across_layers(edges)
    assert len(private) == 1, private
    assert private[0].endswith(
        "kinematics.py:1: uuvpid.physics.kinematics -> uuvpid.control.lyapunov imports _gains"
    ), private
    assert len(unresolved) == 1 and unresolved[0].endswith("control/lyapunov.py:3: uuvpid.control.nope")


def test_the_graph_sees_relative_absolute_and_function_level_imports(graph):
    edges, _ = graph
    pairs = {(e.importer, e.imported) for e in edges}
    for pair in [
        ("uuvpid.config", "uuvpid.control.registry"),  # from .control import registry
        ("uuvpid.control.loop_kernels", "uuvpid.physics.kernels"),  # from ..physics.kernels
        ("uuvpid.commands.study", "uuvpid.learning.train"),  # inside a function
        ("uuvpid.interop.envs.setpoint", "uuvpid.control.closed_loop"),
    ]:  # from ...control
        assert pair in pairs, pair
    assert len(pairs) > 100


# ----------------------------------------------------------------------------- docs/architecture.md §1


def test_every_package_import_resolves_to_a_module(graph):
    _, unresolved = graph
    assert not unresolved, "imports of uuvpid modules that do not exist:\n" + "\n".join(unresolved)


def test_every_module_has_a_layer():
    missing = [m for m in module_files() if layer_of(m) is None]
    assert not missing, f"modules in no layer of docs/architecture.md §1 (add them to LAYERS): {missing}"


def test_the_import_graph_has_no_cycle(graph):
    cycles = import_cycles(graph[0])
    assert not cycles, "import cycles:\n" + "\n\n".join(
        " -> ".join([c[0].importer] + [e.imported for e in c]) + "\n" + "\n".join(f"  {e}" for e in c)
        for c in cycles
    )


def test_only_the_study_layer_and_above_import_train(graph):
    study = LAYER_NAMES.index("study")
    bad = [str(e) for e in graph[0] if e.imported == "uuvpid.learning.train" and layer_of(e.importer) < study]
    assert any(e.imported == "uuvpid.learning.train" for e in graph[0])  # the check sees train's importers
    assert not bad, "modules below the study layer import uuvpid.learning.train:\n" + "\n".join(bad)


def test_no_module_imports_a_higher_layer(graph):
    bad = upward_imports(graph[0])
    assert not bad, "imports of a higher layer (docs/architecture.md §1):\n" + "\n".join(bad)


def test_underscore_names_are_imported_only_within_a_layer(graph):
    bad = private_imports_across_layers(graph[0])
    assert not bad, "underscore names imported from another layer:\n" + "\n".join(bad)


# ----------------------------------------------------------------------------- citations in src/


def _source_texts():
    """(path, text) of every text file under src/, but build products (caches, egg-info)."""
    for path in sorted(SRC.rglob("*")):
        if not path.is_file() or any(p == "__pycache__" or p.endswith(".egg-info") for p in path.parts):
            continue
        try:
            yield path, path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue


FOREIGN = ("DESIGN §", "DESIGN.md", "lyapunov_math", "uuv_simulator_physics", "../shared")


def test_src_cites_no_document_outside_the_repository():
    bad = [
        f"{path.relative_to(ROOT)}:{i}: {word!r}"
        for path, text in _source_texts()
        for i, line in enumerate(text.splitlines(), 1)
        for word in FOREIGN
        if word in line
    ]
    assert not bad, "citations of documents outside the repository:\n" + "\n".join(bad)


DOC_CITATION = re.compile(r"docs/([\w.-]+?\.md)(?: §(\d+(?:\.\d+)?))?")


def test_docs_cited_in_src_exist_with_their_sections():
    texts = list(_source_texts())
    cited = 0
    bad = []
    for path, text in texts:
        for i, line in enumerate(text.splitlines(), 1):
            for doc, section in DOC_CITATION.findall(line):
                cited += 1
                where = f"{path.relative_to(ROOT)}:{i}: docs/{doc}"
                if not (DOCS / doc).is_file():
                    bad.append(f"{where} does not exist")
                elif section and not re.search(
                    rf"^#+ §{re.escape(section)}\b", (DOCS / doc).read_text(), re.M
                ):
                    bad.append(f"{where} has no section §{section}")
    assert cited > 10  # the pattern still matches how src/ cites the docs
    assert not bad, "broken citations of docs/:\n" + "\n".join(bad)


# ----------------------------------------------------------------------------- the flat legacy names


@pytest.mark.parametrize("flat, home", list(flat_names().items()))
def test_flat_module_name_is_the_layered_module(flat, home):
    if flat == "envs":
        pytest.importorskip("gymnasium")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        assert importlib.import_module(f"uuvpid.{flat}") is importlib.import_module(f"uuvpid.{home}")


@pytest.mark.slow  # a fresh interpreter importing the kernels
def test_flat_names_of_the_first_releases_warn_and_work_in_a_fresh_interpreter():
    # a fresh process: the finder must work from a cold start, as in an old script
    code = "\n".join(
        [
            "import warnings",
            "warnings.simplefilter('error', DeprecationWarning)",
            "import uuvpid, uuvpid.physics.kinematics, uuvpid.control.lyapunov",
            "for stmt in ['import uuvpid.kinematics', 'from uuvpid import lyapunov', 'uuvpid.optim']:",
            "    try:",
            "        exec(stmt)",
            "    except DeprecationWarning as w:",
            "        assert 'deprecated flat name' in str(w), w",
            "    else:",
            "        raise AssertionError(stmt + ' did not warn')",
            "warnings.simplefilter('ignore', DeprecationWarning)",
            "import uuvpid.kinematics",
            "assert uuvpid.kinematics is uuvpid.physics.kinematics",
            "from uuvpid import lyapunov",
            "assert lyapunov is uuvpid.control.lyapunov",
            "from uuvpid.learning.optim import CEM",
            "assert uuvpid.optim.CEM is CEM",
            "import uuvpid.optim as o; assert o.__spec__.name == 'uuvpid.learning.optim', o.__spec__.name",
            # the verbs took the names of two flat modules: the functions, and a clear error
            "from uuvpid.learning.train import train",
            "from uuvpid.study.evaluate import evaluate",
            "assert uuvpid.train is train and uuvpid.evaluate is evaluate",
            "try:",
            "    import uuvpid.train",
            "except ModuleNotFoundError as e:",
            "    assert 'uuvpid.learning.train' in str(e), e",
            "else:",
            "    raise AssertionError('import uuvpid.train worked')",
        ]
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


def test_the_package_exports_its_verbs_lazily():
    code = (
        "import sys, uuvpid\n"
        "assert sorted(m for m in sys.modules if m.startswith('uuvpid')) == ['uuvpid'], sys.modules\n"
        "assert not {'numba', 'numpy', 'scipy', 'matplotlib'} & set(sys.modules)\n"
        "missing = [n for n in uuvpid.__all__ if not hasattr(uuvpid, n)]\n"
        "assert not missing, missing\n"
        "assert callable(uuvpid.simulate_closed_loop) and callable(uuvpid.reproduce)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


# ----------------------------------------------------------------------------- light imports


@pytest.mark.parametrize(
    "module, heavy",
    [
        ("uuvpid.config", ("numba", "cma")),  # read by `uuvpid plot`; pycma alone costs ~2 s
        ("uuvpid.control.registry", ("numba",)),  # read by the configuration
        ("uuvpid.study.plots", ("numba",)),
        ("uuvpid.study.report", ("numba",)),
        ("uuvpid.interop.runtime", ("numba", "scipy", "matplotlib", "tqdm")),  # deployable: numpy alone
    ],
)
def test_light_modules_do_not_load_heavy_packages(module, heavy):
    code = (
        f"import sys, {module}\n"
        f"bad = sorted({{m.partition('.')[0] for m in sys.modules}} & {set(heavy)!r})\n"
        "own = sorted(m for m in sys.modules if m.startswith('uuvpid'))\n"
        "print(','.join(bad)); print(' '.join(own))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    bad, own = (r.stdout.splitlines() + ["", ""])[:2]
    assert bad == "", f"import {module} loads {bad}; it loaded these uuvpid modules: {own}"


# ---------------------------------------------------------------------------------------------
# The run directory's file names live in uuvpid/rundir.py (issue 25, item 4)

# Modules allowed to spell a run-directory file name as a path, with why (none: every module
# names them through `uuvpid.rundir`, RunDir / TrainDir).
RUNDIR_NAME_ALLOWED: dict[str, set[str]] = {}


def _run_dir_names() -> list[str]:
    from uuvpid import rundir

    return sorted(
        v for k, v in vars(rundir).items() if k.isupper() and isinstance(v, str) and re.search(r"\.\w+$", v)
    )


def _string_constants(tree: ast.AST):
    """(line, text) of every string constant that is not a docstring."""
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docs.add(id(body[0].value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def test_run_directory_file_names_are_spelled_only_in_rundir():
    names = _run_dir_names()
    assert {"metrics.json", "timeseries.npz", "policy.npz", "config.toml", "train_log.csv"} <= set(names)
    # a path: the name alone, or after folders ("train/*/policy.npz"); the name inside a sentence
    # (an error message, a help text) is prose for the user, not a path the code builds
    pattern = re.compile(r"^(?:[\w.*<>{}-]*/)*(" + "|".join(map(re.escape, names)) + r")$")
    found: dict[str, set[str]] = {}
    where: list[str] = []
    for mod, path in module_files().items():
        if mod == "uuvpid.rundir":
            continue
        for line, text in _string_constants(ast.parse(path.read_text(encoding="utf-8"))):
            for name in pattern.findall(text.strip()):
                found.setdefault(mod, set()).add(name)
                if name not in RUNDIR_NAME_ALLOWED.get(mod, set()):
                    where.append(f"{_rel(path)}:{line}: {name!r}")
    assert not where, (
        "run-directory file names outside uuvpid/rundir.py (use RunDir/TrainDir):\n" + "\n".join(where)
    )
    stale = {
        m: sorted(a - found.get(m, set())) for m, a in RUNDIR_NAME_ALLOWED.items() if a - found.get(m, set())
    }
    assert not stale, f"allowed but no longer spelled (shorten RUNDIR_NAME_ALLOWED): {stale}"
