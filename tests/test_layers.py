"""The package's folders are its layers (README, "Layout"): each module imports only its own layer and those below.

Read from the source with ``ast`` (no import is run), so an upward import anywhere, at the top of a module or
inside a function, fails here with the module and line named.
"""

import ast
from pathlib import Path

import taichi_leaf

PKG = Path(taichi_leaf.__file__).parent
# lowest first; a module may import its own layer and those before it
LAYERS = ("files", "fe", "leafspring", "ride", "diagnosis", "face")
TOP = {"io": "files", "files": "files", "checkpoint": "files", "interrupt": "files", "cli": "face", "bench": "face"}


def layer_of(parts):
    """Layer of module taichi_leaf.<parts...>: a subpackage is its own layer (viz apart), the package root
    (init) the lowest, the top-level modules by TOP."""
    if not parts:
        return "files"
    if parts[0] in LAYERS or parts[0] == "viz":
        return parts[0]
    assert parts[0] in TOP, f"taichi_leaf.{parts[0]}: a top-level module this test does not know: give it a layer"
    return TOP[parts[0]]


def package_imports(path, pkg=PKG):
    """(line, module parts under taichi_leaf) of every import of the package in the file at path, which lies
    in the package folder pkg. ``from X import name`` counts as X.name where X is a package, else as X."""
    here = list(path.relative_to(pkg).parts[:-1])
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            parts = node.module.split(".") if node.module else []
            if node.level:
                base = here[:len(here) - (node.level - 1)] + parts
            elif parts and parts[0] == "taichi_leaf":
                base = parts[1:]
            else:
                continue
            for alias in node.names:
                is_pkg = (pkg.joinpath(*base) / "__init__.py").exists()
                yield node.lineno, base + [alias.name] if is_pkg else base
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "taichi_leaf":
                    yield node.lineno, alias.name.split(".")[1:]


def allowed(mine, theirs):
    """Whether a module of layer ``mine`` may import one of layer ``theirs``."""
    if mine == "viz":
        return theirs in ("viz", "files")          # figures read files only
    if theirs == "viz":
        return True                                # figures, from the files a layer wrote
    return LAYERS.index(theirs) <= LAYERS.index(mine)


def exists(pkg, target):
    """Whether taichi_leaf.<target> is a module or package in the package folder pkg, or a name defined in a
    package's __init__ (``from taichi_leaf import init``)."""
    where = pkg.joinpath(*target)
    return (where.with_suffix(".py").exists() or (where / "__init__.py").exists()
            or (where.parent / "__init__.py").exists() and not where.is_dir())


def upward_imports(pkg):
    """Every import in the package folder pkg against the layers or of nothing there, as 'file:line (layer)
    imports ...'; and the number of package imports seen."""
    wrong, seen = [], 0
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg).with_suffix("").parts
        if rel == ("__init__",):
            continue            # init(), the entry point, loads the engine's front-end memos
        mine = layer_of(list(rel))
        for line, target in package_imports(path, pkg):
            seen += 1
            if not exists(pkg, target):
                wrong.append(f"{path.relative_to(pkg.parent)}:{line} imports taichi_leaf.{'.'.join(target)}: "
                             f"no such module")
            elif not allowed(mine, layer_of(target)):
                wrong.append(f"{path.relative_to(pkg.parent)}:{line} ({mine}) imports taichi_leaf."
                             f"{'.'.join(target)} ({layer_of(target)})")
    return wrong, seen


def test_every_module_imports_only_its_layer_and_those_below():
    wrong, seen = upward_imports(PKG)
    assert seen > 150, f"only {seen} package imports found: the scan lost them"
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


def test_the_scan_catches_an_upward_import_inside_a_function_and_a_missing_module(tmp_path):
    pkg = tmp_path / "taichi_leaf"
    for sub in ("", "fe", "ride", "viz", "diagnosis"):
        (pkg / sub).mkdir(parents=True, exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    for mod in ("io", "fe/mesh", "fe/solver", "ride/study", "viz/diagnosis"):
        (pkg / f"{mod}.py").write_text("")
    (pkg / "fe" / "x.py").write_text("from .mesh import m\n\n\ndef f():\n    from ..ride.study import study\n"
                                     "    from .. import io\n")
    (pkg / "viz" / "plot.py").write_text("from taichi_leaf.fe import solver\nfrom taichi_leaf.io import read_csv\n")
    (pkg / "diagnosis" / "d.py").write_text("from ..viz.diagnosis import figures\nfrom .viz.diagnosis import figures\n")
    wrong, seen = upward_imports(pkg)
    assert seen == 7
    assert wrong == ["taichi_leaf/diagnosis/d.py:2 imports taichi_leaf.diagnosis.viz.diagnosis: no such module",
                     "taichi_leaf/fe/x.py:5 (fe) imports taichi_leaf.ride.study (ride)",
                     "taichi_leaf/viz/plot.py:1 (viz) imports taichi_leaf.fe.solver (fe)"]
