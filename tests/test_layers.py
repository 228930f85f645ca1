"""The package's layers: no import cycle, no private name taken from another module (imports at any depth,
and ``module._name`` on an imported quadjax module). Private modules (``quadjax._components``,
``quadjax._pytree``) are the package's shared internals and may be imported anywhere."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "quadjax"


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        out[name] = ast.parse(path.read_text(), filename=str(path))
    return out


def _edges(name: str, tree: ast.Module, modules: set[str]) -> tuple[set[str], list[str]]:
    """Modules of the package that ``name`` imports, and the private names it takes from them."""
    deps: set[str] = set()
    private: list[str] = []
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules:
                    deps.add(a.name)
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "quadjax":
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if full in modules:  # from quadjax import dynamics
                    deps.add(full)
                    aliases[a.asname or a.name] = full
                elif node.module in modules:
                    deps.add(node.module)
                    if a.name.startswith("_") and not node.module.split(".")[-1].startswith("_"):
                        private.append(f"{name} takes {a.name} from {node.module}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            target = aliases[node.value.id]
            if (
                node.attr.startswith("_")
                and not node.attr.startswith("__")
                and not target.split(".")[-1].startswith("_")
            ):
                private.append(f"{name} uses {target}.{node.attr}")
    deps.discard(name)
    return deps, private


def test_no_import_cycle_and_no_private_cross_import():
    trees = _modules()
    names = set(trees)
    graph, private = {}, []
    for name, tree in trees.items():
        deps, priv = _edges(name, tree, names)
        graph[name] = {d for d in deps if d != "quadjax"}  # the package's __init__ re-exports; not a layer
        private += priv
    assert not private, private
    # Depth-first search for a cycle (every import counts, also those inside functions).
    state: dict[str, int] = {}
    cycles = []

    def visit(n, path):
        state[n] = 1
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                cycles.append(path[path.index(d) :] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert not cycles, cycles
    # Core at the bottom, each use case its own package above it: a package imports only the core and
    # the packages listed for it here (the CLI sits on top of everything).
    above = {
        "quadjax.control": {"quadjax.control"},
        "quadjax.trajopt": {"quadjax.trajopt", "quadjax.control"},
        "quadjax.sysid": {"quadjax.sysid", "quadjax.control"},
        "quadjax.envs": {"quadjax.envs", "quadjax.control"},
    }
    packages = set(above)

    def package(m):
        return next((p for p in packages if m == p or m.startswith(p + ".")), None)

    wrong = []
    for n, deps in graph.items():
        if n == "quadjax" or n == "quadjax.cli" or n.startswith("quadjax.cli."):  # the top level and the CLI sit on top
            continue
        own = package(n)
        allowed = above.get(own, set())
        for d in deps:
            if package(d) is not None and package(d) not in allowed:
                wrong.append(f"{n} imports {d}")
    assert not wrong, wrong
    # The layer the linear controllers and trajectory optimisation share sits in the core, below both.
    assert package("quadjax.linearize") is None


def test_every_module_declares_its_public_names_and_no_function_hides_a_module():
    """Each public module has ``__all__``, every name in it exists; no package attribute named like one of its
    submodules is anything but that submodule (``quadjax.simulate`` is the function, ``quadjax.simulation``
    the module). The environments need the rl extra and are checked where brax is installed."""
    import importlib
    import importlib.util
    import types

    names = [n for n in _modules() if not any(part.startswith("_") for part in n.split(".")[1:])]
    if importlib.util.find_spec("brax") is None:
        names = [n for n in names if not n.startswith("quadjax.envs")]
    missing, absent, hidden = [], [], []
    for name in names:
        mod = importlib.import_module(name)
        if not hasattr(mod, "__all__"):
            missing.append(name)
            continue
        absent += [f"{name}.{n}" for n in mod.__all__ if not hasattr(mod, n)]
        if (PACKAGE.parent / name.replace(".", "/") / "__init__.py").exists():
            for sub in (PACKAGE.parent / name.replace(".", "/")).glob("*.py"):
                attr = getattr(mod, sub.stem, None)
                if sub.stem != "__init__" and attr is not None and not isinstance(attr, types.ModuleType):
                    hidden.append(f"{name}.{sub.stem} is {attr!r}, not the module")
    assert not missing, missing
    assert not absent, absent
    assert not hidden, hidden
    import quadjax as qj

    assert callable(qj.simulate) and isinstance(qj.simulation, types.ModuleType)
    assert callable(qj.sysid.identify) and isinstance(qj.sysid.identification, types.ModuleType)
