"""The shape of the package: no import circles, the algorithm named only in its modules and the registry, and one
rule for resolving a run's algorithm and trainer."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from autorl_gym.config import SEARLConfig
from autorl_gym.env import SEARLEnv
from autorl_gym.registry import registered
from autorl_gym.searl import SEARL

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autorl_gym", "agents")


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """Every module of ours that ``name`` imports, at module level or inside a function (``TYPE_CHECKING`` blocks
    aside): a deferred import still closes a circle."""
    tree = ast.parse(path.read_text())
    typing_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for stmt in node.body
        for inner in ast.walk(stmt)
    }
    targets: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets.add(base)
            targets.update(f"{base}.{alias.name}" for alias in node.names)
    result = set()
    for target in targets:
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != name and not name.startswith(target + "."):  # a parent package is not a cycle
            result.add(target)
    return result


def test_no_module_imports_itself_through_others():
    known = modules()
    graph = {name: imported(name, path, known) for name, path in known.items()}
    circles = []
    for start in graph:  # a path from a module back to itself
        stack, seen = [(start, [start])], set()
        while stack:
            node, path = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    circles.append(path)
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, path + [nxt]))
    assert not circles, f"import circles: {sorted({' -> '.join(c + [c[0]]) for c in circles})[:5]}"


ALGORITHM_HOMES = ("autorl_gym/algorithms/", "autorl_gym/registry.py", "autorl_gym/config.py", "autorl_gym/choices.py")
"""Where an algorithm's name may be written: its modules and the registry (with the configuration's sections)."""


def algorithm_folders() -> set[str]:
    return {p.name for p in (ROOT / "autorl_gym" / "algorithms").iterdir() if (p / "__init__.py").exists()}


def test_no_module_outside_an_algorithms_folder_imports_it():
    """The core (and agents, the app) reach an algorithm only through the registry and the protocol; another
    algorithm may build on one (SAC, DDPG on TD3), through its package's public names only, never its modules."""
    known = modules()
    folders = algorithm_folders()
    assert {"td3", "dqn", "sac", "ddpg"} <= folders
    found = []
    for name, path in known.items():
        parts = name.split(".")
        own = parts[2] if parts[:2] == ["autorl_gym", "algorithms"] and len(parts) > 2 else None
        for target in imported(name, path, known):
            tparts = target.split(".")
            if tparts[:2] != ["autorl_gym", "algorithms"] or len(tparts) < 3 or tparts[2] not in folders:
                continue
            if tparts[2] == own:
                continue
            if own in folders and len(tparts) == 3:  # another algorithm's package: its public names
                continue
            found.append(f"{name} imports {target}")
    assert not found, found


def test_no_algorithm_is_branched_on_outside_its_modules_and_the_registry():
    names = set(registered())
    found = []
    for path in modules().values():
        relative = path.relative_to(ROOT).as_posix()
        if relative.startswith(ALGORITHM_HOMES):
            continue
        tree = ast.parse(path.read_text())
        docstrings = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body
            and isinstance(node.body[0], ast.Expr)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value in names and id(node) not in docstrings:
                found.append(f"{relative}:{node.lineno} {node.value!r}")
    assert not found, f"algorithm names outside the algorithm modules and the registry: {found}"


@pytest.mark.parametrize(
    "settings",
    [
        dict(task="CartPole-v1", population_size=20),  # DQN: "auto" stacks from 20 members on
        dict(task="CartPole-v1", population_size=3),
        dict(task="Pendulum-v1", population_size=3),
        dict(task="Pendulum-v1", population_size=3, reset_learner=False),
    ],
    ids=["dqn-20", "dqn-3", "td3", "td3-kept-learner"],
)
def test_searl_and_the_env_resolve_the_same_algorithm_and_trainer(settings):
    """The one rule (:func:`autorl_gym.algorithms.resolve_run`): ``SEARL(cfg)`` without Gymnasium trains with the
    backend ``SEARLEnv`` does for the same config, and records the resolved names in its config."""
    cfg = SEARLConfig.from_kwargs(**settings, budget=100_000)
    env = SEARLEnv(cfg)
    searl = SEARL(cfg, seed=0)
    try:
        assert cfg.run.algorithm == "auto" and cfg.run.trainer == "auto"  # the caller's config is not changed
        assert (searl.cfg.run.algorithm, searl.cfg.run.trainer) == (env.config.run.algorithm, env.trainer_backend)
        assert searl.trainer_backend == env.trainer_backend and searl.algorithm.name == env.config.run.algorithm
    finally:
        searl.close()
        env.close()


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda c: c["run"].update(evaluator="batched"), "'batched' is now called 'lockstep'"),
        (lambda c: c["experiment"].update(method="td3"), "'td3' is now called 'single'"),
    ],
    ids=["evaluator", "method"],
)
def test_a_checkpoint_with_a_renamed_value_is_one_error_naming_the_new_name(tmp_path, damage, needle):
    from autorl_gym.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

    env = SEARLEnv(task="Pendulum-v1", population_size=2, hidden_sizes=[8], min_eval_steps=50, budget=2000)
    env.reset(seed=0)
    data = load_checkpoint(env.save(tmp_path / "new.pt"))
    env.close()
    damage(data["config"])
    save_checkpoint(tmp_path / "old.pt", {k: v for k, v in data.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match=needle):
        SEARLEnv.load(tmp_path / "old.pt")


def imports_of(name: str, path: Path) -> list[tuple[str, str | None, int]]:
    """Every import of module ``name`` (``TYPE_CHECKING`` blocks and function bodies too) as ``(module, name
    imported from it or None, line)``, relative imports resolved."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            found += [(base, alias.name, node.lineno) for alias in node.names]
    return found


def within(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


APPLICATION = ("autorl_gym.app", "autorl_gym.__main__")
"""The application layer (``python -m autorl_gym`` is the command line's entry point): it may import the core's
internals and the controllers."""


def test_agents_import_only_the_public_names_of_autorl_gym():
    """The controllers use the library as a third party would: ``from autorl_gym import X`` of a name in
    ``autorl_gym.__all__``, never a submodule."""
    import autorl_gym

    public = set(autorl_gym.__all__)
    found = []
    for name, path in modules().items():
        if not within(name, "agents"):
            continue
        for module, imported_name, line in imports_of(name, path):
            private = within(module, "autorl_gym") and (module != "autorl_gym" or imported_name not in public)
            if private:
                found.append(f"{path.relative_to(ROOT)}:{line} {module}{'.' + imported_name if imported_name else ''}")
    assert not found, f"agents reaches past autorl_gym's public names: {found}"


def test_the_core_imports_neither_the_application_layer_nor_the_controllers():
    """Every module of ``autorl_gym`` outside :data:`APPLICATION` works without ``autorl_gym.app`` and ``agents``
    (at module level, inside a function or for type checking)."""
    found = []
    for name, path in modules().items():
        if within(name, "agents", *APPLICATION):
            continue
        for module, imported_name, line in imports_of(name, path):
            target = f"{module}.{imported_name}" if imported_name else module
            if within(module, "agents", "autorl_gym.app") or within(target, "autorl_gym.app"):
                found.append(f"{path.relative_to(ROOT)}:{line} {target}")
    assert not found, f"the core imports the application layer or agents: {found}"
