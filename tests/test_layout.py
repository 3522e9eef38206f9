"""The package layout: each layer imports only the layers below it, every folder is a package (so a
wheel holds it), and the import paths that leaderboard-pinned agent files use keep working."""

import ast
import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import con_bench
from con_bench.old_paths import MOVED, new_names

PACKAGE = Path(con_bench.__file__).parent
# A layer may import the layers listed for it (and itself); errors, files and progress are for everyone.
ALLOWED = {
    "envs": set(),
    "parallel": set(),
    "agent": {"envs"},
    "streams": {"envs"},
    "evaluation": {"envs", "agent", "streams", "parallel"},
    "analysis": {"envs", "agent", "streams", "evaluation"},
    "models": {"envs", "agent"},
    "training": {"envs", "agent", "streams", "evaluation", "models", "parallel"},
    "leaderboard": {"envs", "agent", "streams", "evaluation", "parallel"},
}
SHARED = {"errors", "files", "progress"}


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


def test_every_folder_of_the_package_is_a_layer_the_rule_knows():
    folders = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    assert folders - {"cli"} == set(ALLOWED)


def test_the_import_paths_of_pinned_agent_files_keep_their_signatures():
    from con_bench.envs.experts import ExploringExpert, OracleExpert
    from con_bench.models.policy import make_agent_from_checkpoint
    from con_bench.training.rl import RLAgent

    sys.modules.pop("con_bench.experts", None), sys.modules.pop("con_bench.rl", None)
    with pytest.warns(DeprecationWarning, match="con_bench.experts has moved to con_bench.envs.experts"):
        old_experts = importlib.import_module("con_bench.experts")
    with pytest.warns(DeprecationWarning, match="con_bench.rl has moved"):
        old_rl = importlib.import_module("con_bench.rl")
    assert old_experts.OracleExpert is OracleExpert and old_experts.ExploringExpert is ExploringExpert
    assert old_rl.RLAgent is RLAgent
    # pinned agent files pass these, by position or name; later parameters need defaults
    parameters = inspect.signature(make_agent_from_checkpoint).parameters
    assert list(parameters)[:5] == ["path", "spec", "device", "name", "sha256"]
    assert all(p.default is not inspect.Parameter.empty for p in list(parameters.values())[5:])
    assert list(parameters)[5:] == ["temperature", "map_guidance"]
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


# Every import path the docs have given agent writers, past and present (read from the repository's
# history of README.md and docs/), with a name each must still provide.
DOCUMENTED_IMPORTS = [
    ("con_bench.models.policy", "make_agent_from_checkpoint"),
    ("con_bench.experts", "ExploringExpert"),
    ("con_bench.experts", "OracleExpert"),
    ("con_bench.rl", "RLAgent"),
    ("con_bench.rl", "plot_learning_curves"),
    ("con_bench.maze", "ConMazeEnv"),
    ("con_bench.maze", "LANDMARKS"),
    ("con_bench.room.env", "ConRoomEnv"),
    ("con_bench.room.layout", "make_item"),
    ("con_bench.room.core", "RoomDynamics"),
    ("con_bench.envs.room.core", "RoomDynamics"),
    ("con_bench.planning", "PrivilegedScene"),
    ("con_bench.splits", "Protocol"),
    ("con_bench.streams", "run_stream"),
    ("con_bench.rollout", "run_stream"),
    ("con_bench.evaluation.runner", "run_stream"),
    ("con_bench.datasets", "manifest_sha256"),
    ("con_bench.integrity", "agent_seed"),
    ("con_bench.evaluation.seeding", "agent_seed"),
    ("con_bench.sb3", "make_vec_env"),
    ("con_bench.training.vec_env", "TaskStatisticsCallback"),
    ("con_bench.training.task_statistics", "RecordTaskStatisticsVector"),
    ("con_bench.training.imitation", "plot_training_curves"),
    ("con_bench.envs.contract", "PrivilegedInfo"),
    ("con_bench", "evaluate_agent"),
    ("con_bench", "make_spec"),
    ("con_bench", "make_protocol"),
]


def test_every_import_path_the_docs_have_given_still_works_in_a_fresh_interpreter():
    # A fresh interpreter, as a user's script would meet them (this one has imported the new paths already).
    lines = ["import warnings", "warnings.simplefilter('ignore')"]
    lines += [f"from {module} import {name}" for module, name in DOCUMENTED_IMPORTS]
    lines.append("import con_bench.evaluation.agent_host")
    result = subprocess.run([sys.executable, "-c", "\n".join(lines)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr


def test_an_old_path_is_the_new_module_and_warns_naming_where_it_went():
    from con_bench.envs.room import env as room_env

    for name in ("con_bench.room", "con_bench.room.env", "con_bench.integrity"):
        sys.modules.pop(name, None)  # another test may have imported them (the warning comes once)
    with pytest.warns(DeprecationWarning, match="con_bench.room.env has moved to con_bench.envs.room.env"):
        old = importlib.import_module("con_bench.room.env")
    assert old is room_env
    with pytest.warns(DeprecationWarning, match="con_bench.integrity has moved"):
        integrity = importlib.import_module("con_bench.integrity")
    from con_bench.agent.seeding import agent_seed
    from con_bench.leaderboard.integrity import sign

    assert integrity.agent_seed is agent_seed and integrity.sign is sign


def test_every_old_name_points_at_a_module_that_exists_and_is_no_module_of_its_own():
    for old in MOVED:
        assert not (PACKAGE.parent / (old.replace(".", "/") + ".py")).exists(), f"{old} is a module again"
        assert not (PACKAGE.parent / old.replace(".", "/") / "__init__.py").exists(), f"{old} is a package again"
        for new in new_names(old):
            assert importlib.util.find_spec(new) is not None, f"{old} points at {new}, which does not exist"


def test_no_product_module_imports_an_old_path():
    wrong = []
    for path in [*PACKAGE.rglob("*.py"), *(PACKAGE.parent / "benchmarks").glob("*.py")]:
        wrong += [f"{path.name} imports {name}" for name in imported_modules(path) if new_names(name) is not None]
    assert not wrong, "\n".join(wrong)


# What a user runs: the command line, the Python API, the envs Gymnasium makes, the agent host the
# evaluator starts, and what agent files import. Every product module is reached from one of them.
ENTRY_POINTS = {
    "con_bench.cli",
    "con_bench.cli.__main__",
    "con_bench.api",
    "con_bench.envs.maze.env",
    "con_bench.envs.room.env",
    "con_bench.evaluation.agent_host",
    "con_bench.old_paths",
}


def test_no_product_module_exists_for_tests_alone():
    graph = module_graph()
    roots = set(ENTRY_POINTS)
    for agent_file in (PACKAGE.parent / "agents").glob("*.py"):
        roots |= {m for m in imported_modules(agent_file) if m in graph}
    for target in MOVED.values():
        roots |= {t for t in ((target,) if isinstance(target, str) else target) if t in graph}
    seen, todo = set(), list(roots)
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        parent = module.rpartition(".")[0]
        todo += [*graph.get(module, ()), *([parent] if parent in graph else [])]
    assert sorted(set(graph) - seen) == []


def test_no_product_module_reads_a_test_hook_from_the_environment():
    hooks = [p for p in PACKAGE.rglob("*.py") if "KILL_ONCE" in p.read_text() or "fault_point" in p.read_text()]
    assert hooks == []


def test_no_function_is_over_80_lines():
    long = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 80:
                long.append(
                    f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})"
                )
    assert long == []


def error_family() -> set[str]:
    """Names of ConBenchError and every class deriving from it in the package (read from the source)."""
    bases = {}
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                bases[node.name] = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
    family = {"ConBenchError"}
    while True:
        more = {name for name, parents in bases.items() if parents & family} - family
        if not more:
            return family
        family |= more


def test_the_command_line_catches_one_error_family():
    # Handlers let the family through to main (cli/__init__.py); only rollout catches it, to say what video is kept.
    family = error_family()
    catching = []
    for path in (PACKAGE / "cli").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ExceptHandler) and node.type is not None:
                names = {n.id if isinstance(n, ast.Name) else getattr(n, "attr", "") for n in ast.walk(node.type)} - {
                    ""
                }
                if names & family and not (path.name in ("__init__.py", "rollout.py") and names == {"ConBenchError"}):
                    catching.append(f"{path.name}:{node.lineno} {sorted(names & family)}")
    assert {"LeaderboardError", "DatasetError", "AgentError", "InvalidInput"} <= family
    assert catching == [], "\n".join(catching)


def test_every_error_a_user_can_put_right_is_of_the_family():
    # An exception class of the package's own outside the family would escape main as a traceback.
    own = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and (node.name.endswith("Error") or node.name.endswith("Failure")):
                own.add(node.name)
    assert own - error_family() == set()
