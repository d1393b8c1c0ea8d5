"""The package's layers point one way: every module's imports, parsed, against the table of allowed
dependencies between folders; no cycles; own-module imports at the top of files outside CLI modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pinchbot"

GROUND = {"atomic", "frames", "metrics", "config", "utils"}
# Folder (or ground-floor module) -> the folders it may import, besides itself. Ground floor first
# (atomic and frames; config, which writes with atomic; utils, whose training skeleton reads configs;
# metrics); then perception; then sim, data, models; then policy, control, robot; then eval; then
# the pipeline. The table itself has no circle (a test below checks it).
ALLOWED = {
    "atomic": set(),
    "frames": set(),
    "config": {"atomic"},
    "utils": {"atomic", "config", "frames"},
    "metrics": {"utils", "frames"},
    "perception": GROUND,
    "data": GROUND,
    "sim": GROUND | {"perception", "data"},
    "models": GROUND | {"sim", "data"},
    "policy": GROUND | {"data", "models"},
    "control": GROUND | {"perception", "data"},
    "robot": GROUND | {"perception", "sim", "data", "policy", "control"},
    "eval": GROUND | {"perception", "sim", "data", "models", "policy", "control"},
    # Latent-noise steering (RL on the frozen policy's noise): beside eval, over the env and the policy.
    "steer": GROUND | {"perception", "sim", "data", "models", "policy", "control"},
    "pipeline": GROUND
    | {"perception", "sim", "data", "models", "policy", "control", "robot", "eval", "steer"},
}
# The package root registers the env and offers a lazy load_policy (so `import pinchbot` stays light).
LAZY_OK = {"pinchbot"}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _part(module: str) -> str | None:
    """The folder (or ground-floor module) a ``pinchbot.*`` module belongs to; None for the root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _is_cli(module: str) -> bool:
    return module == "pinchbot.cli" or module.endswith(".cli")


def _own_imports(tree: ast.Module, module: str):
    """(imported module, is_top_level) for every import of a pinchbot module."""
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        names = []
        if (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and (node.module or "").startswith("pinchbot")
        ):
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("pinchbot")]
        known = [n for n in names if n in MODULES] or names[:1]
        for name in known:
            yield name, id(node) in top


MODULES = {name for name, _ in _modules()}
IMPORTS = {name: list(_own_imports(ast.parse(path.read_text()), name)) for name, path in _modules()}


def test_the_dependency_table_names_every_folder_of_the_package():
    parts = {_part(m) for m in MODULES} - {None, "cli", "__main__"}
    assert parts <= set(ALLOWED), f"folders without a row in ALLOWED: {sorted(parts - set(ALLOWED))}"


def test_no_module_imports_a_layer_above_its_own():
    upward = []
    for module, imports in IMPORTS.items():
        src = _part(module)
        if src is None or src not in ALLOWED:  # a folder's CLI module too: its commands are its layer's
            continue
        for target, _ in imports:
            dst = _part(target)
            if dst is not None and dst != src and dst not in ALLOWED[src]:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports against the layer table:\n" + "\n".join(upward)


def test_own_module_imports_are_at_the_top_of_files_outside_cli_modules():
    hidden = [
        f"{module} -> {target}"
        for module, imports in IMPORTS.items()
        if not _is_cli(module) and module not in LAZY_OK
        for target, top in imports
        if not top
    ]
    assert not hidden, "function-local imports of the package's own modules:\n" + "\n".join(hidden)


def test_there_is_no_import_cycle_between_modules():
    graph = {m: {t for t, top in imps if top and t in MODULES and t != m} for m, imps in IMPORTS.items()}
    # A package's __init__ importing its submodules is not a cycle of the code: drop parent edges.
    graph = {
        m: {t for t in ts if not m.startswith(t + ".") and not t.startswith(m + ".")}
        for m, ts in graph.items()
    }
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t) :] + [t]
            if t not in state and (cycle := visit(t)):
                return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            raise AssertionError("import cycle: " + " -> ".join(cycle))


def test_the_layer_table_has_no_circle_between_folders():
    # A circle in the table (config <-> utils was the last one) would let two folders import each
    # other module by module; every folder must sit on a floor strictly above what it imports.
    floors: dict[str, int] = {}

    def floor(part: str, seen: tuple[str, ...] = ()) -> int:
        assert part not in seen, "circle in ALLOWED: " + " -> ".join((*seen, part))
        if part not in floors:
            floors[part] = 1 + max((floor(t, (*seen, part)) for t in ALLOWED.get(part, ())), default=-1)
        return floors[part]

    for part in ALLOWED:
        floor(part)


# The MPM cross-check is a second system beside the voxel world: only it and the commands that run it
# (``pinchbot sim compare`` / ``sim calibrate``) import it, never the world every user runs.
MPM = "pinchbot.sim.mpm"


def test_the_mpm_cross_check_is_its_own_sub_package_that_the_voxel_world_never_imports():
    assert {"pinchbot.sim.mpm.newton_mpm", "pinchbot.sim.mpm.mls_mpm", "pinchbot.sim.mpm.compare"} <= MODULES
    assert not [m for m in MODULES if m.startswith("pinchbot.sim.") and "mpm" in m and not m.startswith(MPM)]
    users = sorted(
        f"{module} -> {target}"
        for module, imports in IMPORTS.items()
        if not (module == MPM or module.startswith(MPM + ".")) and module != "pinchbot.sim.cli"
        for target, _ in imports
        if target == MPM or target.startswith(MPM + ".")
    )
    assert not users, "modules outside the MPM cross-check importing it:\n" + "\n".join(users)
