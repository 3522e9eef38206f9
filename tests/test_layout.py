"""The package layout: each layer imports only the layers below it, every folder is a package (so a
wheel holds it), and the import paths that leaderboard-pinned agent files use keep working."""

import ast
import inspect
from pathlib import Path

import con_bench

PACKAGE = Path(con_bench.__file__).parent
# A layer may import the layers listed for it (and itself); io and progress are for everyone.
ALLOWED = {
    "envs": set(),
    "evaluation": {"envs", "parallel"},
    "leaderboard": {"envs", "evaluation", "parallel"},
    "models": {"envs", "evaluation"},
    "training": {"envs", "evaluation", "models", "parallel"},
    "parallel": set(),
}
SHARED = {"io", "progress"}


def imported_layers(path: Path) -> set[str]:
    layers = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("con_bench."):
            layers.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            layers.update(a.name.split(".")[1] for a in node.names if a.name.startswith("con_bench."))
    return layers


def test_each_layer_imports_only_the_layers_below_it():
    wrong = []
    for layer, allowed in ALLOWED.items():
        for path in (PACKAGE / layer).rglob("*.py"):
            for other in imported_layers(path) - allowed - SHARED - {layer}:
                wrong.append(f"{path.relative_to(PACKAGE)} imports con_bench.{other}")
    assert not wrong, "\n".join(wrong)


def test_every_source_folder_is_a_package():
    folders = {p.parent for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    assert [str(f) for f in sorted(folders) if not (f / "__init__.py").exists()] == []


def test_the_import_paths_of_pinned_agent_files_keep_their_signatures():
    from con_bench.envs.experts import ExploringExpert, OracleExpert
    from con_bench.experts import ExploringExpert as OldExploringExpert
    from con_bench.experts import OracleExpert as OldOracleExpert
    from con_bench.models.policy import make_agent_from_checkpoint
    from con_bench.rl import RLAgent as OldRLAgent
    from con_bench.training.rl import RLAgent

    assert OldOracleExpert is OracleExpert and OldExploringExpert is ExploringExpert and OldRLAgent is RLAgent
    parameters = list(inspect.signature(make_agent_from_checkpoint).parameters)
    assert parameters == ["path", "spec", "device", "name", "sha256"]
    assert list(inspect.signature(RLAgent).parameters) == ["checkpoint", "algo", "name", "spec", "sha256"]


def test_the_model_kinds_the_command_line_offers_are_the_ones_checkpoints_and_the_trainer_know():
    from con_bench.models import MODEL_KINDS
    from con_bench.models.policy import MODELS
    from con_bench.training.imitation import ADAPTERS

    assert set(MODEL_KINDS) == set(MODELS) == set(ADAPTERS)


def imported_modules(path: Path) -> set[str]:
    """The con_bench modules a file imports, at its top or inside functions (a lazy import still ties two modules)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("con_bench"):
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)  # `from con_bench.x import module`
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names if a.name.startswith("con_bench"))
    return names


def module_graph() -> dict[str, set[str]]:
    files = {p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    module_of = {p: ".".join(("con_bench", *p.relative_to(PACKAGE).with_suffix("").parts)) for p in files}
    module_of = {p: m.removesuffix(".__init__") for p, m in module_of.items()}
    known = set(module_of.values())
    return {m: {n for n in imported_modules(p) if n in known and n != m} for p, m in module_of.items()}


def test_the_module_import_graph_has_no_circle_outside_package_initialisers():
    # A package's __init__ re-exporting its modules points down into them, not across; circles are
    # looked for between modules.
    graph = {m: deps for m, deps in module_graph().items()}
    packages = {m for m in graph if any(other.startswith(m + ".") for other in graph)}
    graph = {m: deps - packages for m, deps in graph.items() if m not in packages}
    state: dict[str, int] = {}
    circles = []

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                circles.append(" -> ".join([*path[path.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not circles, "\n".join(circles)
