"""The import layers of docs/architecture.md, enforced: a module imports only from its own
layer or below (function-level imports included), and imports form no cycle — neither at
module level nor through imports inside functions (a function-level circle is a design circle
too: two modules that each need the other belong together, or one of them holds code that
belongs to the other).

A failure names the importing module, the imported one and both layers; fix the design (move
the code down, or pass the data in) rather than the table, unless the architecture itself
changes — then change docs/architecture.md in the same commit.
"""
from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]

# (layer, module prefix): the first matching prefix (longest first) decides a module's layer
LAYERS = {
    "lifedet.errors": 0, "lifedet.fileio": 0, "lifedet.progress": 0,
    "lifedet.distributions": 0, "lifedet.belief": 0, "lifedet.cachedir": 0,
    "lifedet.memory": 0, "lifedet.jsonsafe": 0, "lifedet.vocab": 0, "lifedet.native": 0,
    "lifedet.tomlsource": 1, "lifedet.cpdcache": 1,
    "lifedet.cpds": 2, "lifedet.mission": 2, "lifedet.rules": 2, "lifedet.resources": 2,
    "lifedet.uncertaintytable": 2,
    "lifedet.bayesnet": 3, "lifedet.uncertainty": 3, "lifedet.kernel": 3, "lifedet.observed": 3, "lifedet.model": 3, "lifedet.modelcache": 3,
    "lifedet.policy": 4,
    "lifedet.solvers": 5, "lifedet.testnet": 5, "lifedet.metrics": 5, "lifedet.conops": 5,
    "lifedet.simulate": 5, "lifedet.figures": 5, "lifedet.formats": 5, "lifedet.executor": 5,
    "lifedet.experiments": 6,
    # the verifier: its own stack above the model and policy layers
    "verify.verdict": 6, "verify.arithmetic": 6,
    "verify.regions": 7,
    "verify.abstraction": 8,
    "verify.subject": 9,
    "verify.properties": 10, "verify.specs": 10, "verify.executor": 10,
    "verify.report": 11, "verify.selfcheck": 11, "verify.html": 11, "verify.storm": 11,
    "verify.run": 12, "verify.study": 12,
    "lifedet.cli": 13, "lifedet.__main__": 13,
}
# the verifier checks a policy; it never solves, runs experiments or parses a command line
FORBIDDEN = {"verify": ("lifedet.solvers", "lifedet.experiments", "lifedet.cli")}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in ("lifedet", "verify"):
        for p in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(p)] = p
    return out


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(imported lifedet/verify module, at module level?) for every import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = set(map(id, tree.body))
    guarded = set()
    for node in tree.body:  # `if TYPE_CHECKING:` blocks are annotations only
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            guarded |= {id(n) for n in ast.walk(node)}
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for n in names:
            if n.split(".")[0] in ("lifedet", "verify") and id(node) not in guarded:
                out.append((n, id(node) in top))
    return out


def _layer(mod: str) -> int | None:
    best = None
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if mod == prefix or mod.startswith(prefix + "."):
            best = LAYERS[prefix]
            break
    return best


MODULES = _modules()


def _resolve(name: str, modules: dict[str, Path] = MODULES) -> str | None:
    """The module an imported name belongs to (`lifedet.model.Model` -> `lifedet.model`)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _import_graph(modules: dict[str, Path], module_level_only: bool) -> nx.DiGraph:
    """importer -> imported module, for every import (or only the module-level ones); a
    package's own parents are left out (importing `a.b` runs `a/__init__` first anyway)."""
    g = nx.DiGraph()
    for mod, path in modules.items():
        for name, top in _imports(path):
            target = _resolve(name, modules)
            if (top or not module_level_only) and target and target != mod \
                    and not mod.startswith(target + "."):
                g.add_edge(mod, target)
    return g


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if m not in ("lifedet", "verify") and _layer(m) is None]
    assert not missing, f"add these modules to LAYERS (and docs/architecture.md): {missing}"


@pytest.mark.parametrize("mod", sorted(m for m in MODULES if _layer(m) is not None))
def test_no_upward_import(mod):
    own = _layer(mod)
    bad = []
    for name, _top in _imports(MODULES[mod]):
        target = _resolve(name)
        if target is None or target in ("lifedet", "verify"):
            continue
        lt = _layer(target)
        if lt is not None and lt > own:
            bad.append(f"{mod} (layer {own}) imports {target} (layer {lt})")
        for pkg, forbidden in FORBIDDEN.items():
            if mod.startswith(pkg + ".") or mod == pkg:
                bad += [f"{mod} imports {target}: {pkg} must not depend on it"
                        for f in forbidden if target == f or target.startswith(f + ".")]
        if mod.startswith("lifedet.") and not mod.startswith("lifedet.cli") and target.startswith("verify"):
            bad.append(f"{mod} imports {target}: only the CLI may use the verifier")
    assert not bad, "\n".join(bad)


def test_no_import_cycles_at_module_level():
    cycles = list(nx.simple_cycles(_import_graph(MODULES, module_level_only=True)))
    assert not cycles, f"import cycles: {cycles[:5]}"


def test_no_import_cycles_through_function_level_imports():
    cycles = list(nx.simple_cycles(_import_graph(MODULES, module_level_only=False)))
    assert not cycles, (f"import circles (function-level imports included): {cycles[:5]}; move "
                        "what one side needs to the side it belongs to")


def test_the_checker_sees_a_function_level_circle(tmp_path):
    """The circle test itself can fail: two modules importing each other inside functions (the
    shape of the old mission <-> uncertainty and backends <-> jobs circles) form a cycle, one
    direction alone does not."""
    (tmp_path / "a.py").write_text("def f():\n    from lifedet.b import g\n    return g\n")
    (tmp_path / "b.py").write_text("from lifedet import a\n\ndef g():\n    return a\n")
    mods = {"lifedet.a": tmp_path / "a.py", "lifedet.b": tmp_path / "b.py"}
    assert list(nx.simple_cycles(_import_graph(mods, module_level_only=False))) != []
    assert list(nx.simple_cycles(_import_graph(mods, module_level_only=True))) == []
    (tmp_path / "a.py").write_text("def f():\n    return 1\n")
    assert list(nx.simple_cycles(_import_graph(mods, module_level_only=False))) == []


def test_the_checker_sees_an_upward_import(tmp_path):
    """The checker itself can fail: a model module importing the verifier is caught."""
    p = tmp_path / "model.py"
    p.write_text("def f():\n    from verify.run import verify_policy\n")
    names = [n for n, _ in _imports(p)]
    assert "verify.run" in names
    assert _layer("verify.run") > _layer("lifedet.model")
