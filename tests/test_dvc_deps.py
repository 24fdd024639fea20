"""Every stage's deps cover the code it runs and the files it reads (issue 12, part 1).

The import closure is static: every ``import`` / ``from ... import`` of a module counts, those
inside function bodies (lazy imports) too, and importing ``a.b.c`` also runs ``a/__init__.py`` and
``a/b/__init__.py``. A ``pearl <sub>`` command runs ``stages/cli.py`` (the entry point, whose own
imports count, e.g. its start-up callback's) and the sub-command's module; the other sub-commands'
modules are imported by the CLI only to register them, so their imports do not count. The check
runs on the templates of dvc.yaml, so it covers every member of a matrix/foreach block, also
blocks that the current params leave empty (e.g. ``ipl`` and ``ipl-run`` in the quick profile).
"""

from __future__ import annotations

import ast
import itertools
import re
import shlex
from functools import cache
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PROJECT_PACKAGES = ("pipeline", "stages")
CLI = "stages/cli.py"
# command options whose value is a file or folder the command reads (the others are outputs or numbers)
INPUT_OPTIONS = {"--labels", "--target", "--rewards", "--policy", "--source-store", "--target-store",
                 "--stores-dir", "--labels-dir", "--paper", "--reports"}
NOT_PATHS = {"constant", "ground-truth"}  # --rewards values that name no file
FOLDER_OPTIONS = {"--stores-dir": ("source", "target")}  # options naming a folder the command reads these from


def module_file(name: str, root: Path = REPO) -> str | None:
    """``pipeline.reward`` -> ``pipeline/reward/__init__.py``; None outside the project's packages."""
    if name.split(".")[0] not in PROJECT_PACKAGES:
        return None
    base = root / name.replace(".", "/")
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path.relative_to(root).as_posix()
    return None


def module_name(rel: str) -> str:
    return rel.removesuffix(".py").removesuffix("/__init__").replace("/", ".")


def _with_parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]  # a.b.c runs a/__init__ and a/b/__init__


LAZY_BUILDER = re.compile(r"(pipeline|stages)(\.\w+)+:\w+")
# the label registry names its builders as "module:function" strings; pipeline/labels/methods.py
# imports them (LabelMethod.build), so they belong to that module's closure, not to the registry's
# (which every stage imports through config validation)
REGISTRY, BUILDER_CALLER = "pipeline/labels/registry.py", "pipeline/labels/methods.py"


def registry_builders(root: Path) -> set[str]:
    tree = ast.parse((root / REGISTRY).read_text(), filename=REGISTRY)
    return {n.value.partition(":")[0] for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and LAZY_BUILDER.fullmatch(n.value)}


# likewise the task suites (pipeline/suites/*.py) name their collectors as "module:function"
# strings that pipeline/suites/collect.py imports (the source and target stages, the harness)
SUITES, COLLECTOR_CALLER = "pipeline/suites", "pipeline/suites/collect.py"


def suite_collectors(root: Path) -> set[str]:
    strings = {n.value for path in sorted((root / SUITES).glob("*.py")) for n in ast.walk(ast.parse(path.read_text()))
               if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    return {s.partition(":")[0] for s in strings if LAZY_BUILDER.fullmatch(s)}


def imported_modules(rel: str, root: Path = REPO) -> set[str]:
    """The project modules one file imports, anywhere in it (lazy imports included), as file paths."""
    tree = ast.parse((root / rel).read_text(), filename=rel)
    package = module_name(rel) if rel.endswith("__init__.py") else module_name(rel).rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                names.update(_with_parents(alias.name))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names.update(_with_parents(base))
            names.update(f"{base}.{alias.name}" for alias in node.names)  # `from pkg import submodule`
    if rel == BUILDER_CALLER:
        for builder in registry_builders(root):
            names.update(_with_parents(builder))
    if rel == COLLECTOR_CALLER:
        for builder in suite_collectors(root):
            names.update(_with_parents(builder))
    return {f for f in map(lambda n: module_file(n, root), names) if f}


@cache
def subcommand_modules(root: Path = REPO) -> dict[str, str]:
    """``pearl`` sub-command -> the file defining it, read from stages/cli.py's registrations."""
    tree = ast.parse((root / CLI).read_text())
    origin = {alias.asname or alias.name: node.module for node in ast.walk(tree)
              if isinstance(node, ast.ImportFrom) and node.module for alias in node.names}
    commands = {}
    for node in ast.walk(tree):
        # app.command()(func) and app.add_typer(group, name="...")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Call) and getattr(node.func.func, "attr", "") == "command":
            func = node.args[0].id
            commands[func.replace("_", "-")] = module_file(origin[func], root)
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_typer":
            name = next(k.value.value for k in node.keywords if k.arg == "name")
            commands[name] = module_file(origin[node.args[0].id], root)
    return commands


def import_closure(sub: str, root: Path = REPO) -> set[str]:
    """Every project module that ``pearl <sub>`` runs (see the module docstring)."""
    own = subcommand_modules(root)[sub]
    others = set(subcommand_modules(root).values()) - {own}
    todo, seen = [CLI, own], set()
    while todo:
        rel = todo.pop()
        if rel in seen:
            continue
        seen.add(rel)
        found = imported_modules(rel, root)
        todo += sorted(found - others) if rel == CLI else sorted(found)
    return seen | {"stages/__init__.py"}


def subcommands(cmd: str) -> list[list[str]]:
    """The argument lists of the ``pearl`` commands in a stage's cmd (`a && b` runs both)."""
    return [args[1:] for part in re.split(r"&&|;", cmd) if (args := shlex.split(part)) and args[0] == "pearl"]


def covers(dep: str, path: str) -> bool:
    dep = dep.rstrip("/")
    return path == dep or path.startswith(dep + "/")


def dvc_stages(text: str) -> dict[str, dict]:
    return yaml.safe_load(text)["stages"]


def stage_deps(stage: dict) -> list[str]:
    body = stage.get("do", stage)
    return [d if isinstance(d, str) else next(iter(d)) for d in body.get("deps", [])]


def stage_outs(stage: dict) -> list[str]:
    body = stage.get("do", stage)
    return [o if isinstance(o, str) else next(iter(o)) for kind in ("outs", "metrics", "plots") for o in body.get(kind, [])]


def uncovered_modules(stages: dict[str, dict], root: Path = REPO) -> dict[str, list[str]]:
    """Stage -> the modules its commands run that none of its deps covers."""
    missing = {}
    for name, stage in stages.items():
        deps = stage_deps(stage)
        modules = set().union(*(import_closure(args[0], root) for args in subcommands(stage.get("do", stage)["cmd"])))
        gaps = sorted(m for m in modules if not any(covers(d, m) for d in deps))
        if gaps:
            missing[name] = gaps
    return missing


def uncovered_inputs(stages: dict[str, dict]) -> dict[str, list[str]]:
    """Stage -> the paths its commands read (input options) that none of its deps or outs covers."""
    missing = {}
    for name, stage in stages.items():
        known = stage_deps(stage) + stage_outs(stage)  # `pearl evaluate` reads what `pearl ipl` just wrote
        gaps = []
        for args in subcommands(stage.get("do", stage)["cmd"]):
            for option, value in zip(args, args[1:]):
                reads = [f"{value}/{sub}" for sub in FOLDER_OPTIONS.get(option, [""])] if option in INPUT_OPTIONS | set(FOLDER_OPTIONS) else []
                gaps += [f"{option} {value} ({path.rstrip('/')})" for path in reads
                         if value not in NOT_PATHS and not any(covers(d, path.rstrip("/")) for d in known)]
        if gaps:
            missing[name] = gaps
    return missing


def report_reads(root: Path = REPO) -> set[str]:
    """The paths under the reports folder that pipeline/report.py opens: the constant part of every
    ``reports / "eval" / f"{name}.json"``-like expression (here ``reports/eval``)."""
    tree = ast.parse((root / "pipeline/report.py").read_text())
    divisions = [n for n in ast.walk(tree) if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Div)]
    inner = {id(n.left) for n in divisions}
    reads = set()
    for node in (n for n in divisions if id(n) not in inner):  # outermost: the whole path expression
        parts = []
        while isinstance(node, ast.BinOp):
            parts.append(node.right)
            node = node.left
        if isinstance(node, ast.Name) and node.id == "reports":
            constant = [p.value for p in itertools.takewhile(lambda p: isinstance(p, ast.Constant), reversed(parts))]
            reads.add("/".join(["reports", *constant]))
    return reads


def _describe(missing: dict[str, list[str]]) -> str:
    return "\n".join(f"  {stage}: {', '.join(items)}" for stage, items in missing.items())


def test_every_stage_dep_covers_the_code_it_runs():
    missing = uncovered_modules(dvc_stages((REPO / "dvc.yaml").read_text()))
    assert not missing, "modules that a stage runs but no dep of it covers (dvc repro would serve stale results):\n" + _describe(missing)


def test_every_stage_dep_covers_the_files_its_command_reads():
    missing = uncovered_inputs(dvc_stages((REPO / "dvc.yaml").read_text()))
    assert not missing, "inputs that no dep of the stage covers:\n" + _describe(missing)


def test_report_declares_every_reports_entry_it_reads():
    report = dvc_stages((REPO / "dvc.yaml").read_text())["report"]
    known = stage_deps(report) + stage_outs(report)
    reads = report_reads()
    assert {"reports/eval", "reports/labels", "reports/curves"} <= reads  # the scan sees the reads it must
    assert not [r for r in reads if not any(covers(k, r) for k in known)], (reads, known)


def test_closure_follows_lazy_imports_and_finds_the_gaps_of_the_original_dvc_yaml():
    """The check has teeth: on the dvc.yaml before issue 12 it finds gaps in every stage (there, with
    that commit's code, 139 modules; 84 without package __init__ files and the CLI entry point, the
    issue's count)."""
    assert "pipeline/rl/ipl.py" in import_closure("ipl")
    assert "pipeline/reward/train.py" in import_closure("ipl")  # lazy: inside the command's body
    assert "pipeline/labels/similarity.py" in import_closure("labels")  # lazy, inside a helper
    assert "pipeline/config.py" in import_closure("report")
    # the command that issue 16 renamed (`pearl similarity`) under its name of today
    original = (REPO / "tests/data/dvc_before_issue12.yaml").read_text().replace("pearl similarity", "pearl task-similarity")
    missing = uncovered_modules(dvc_stages(original))
    assert len(missing) == len(dvc_stages(original)) == 10
    assert "pipeline/reward/train.py" in missing["ipl"] and "pipeline/config.py" in missing["source"]
    assert {"pipeline/collect/scripted.py", "stages/source.py"} <= set(missing["source"])  # a lazy import; the stage itself


def test_common_does_not_import_a_stage_command():
    """stages/common.py is shared by every command: it must not drag one command's code (IQL) into all."""
    closure_of_common = set()
    todo = ["stages/common.py"]
    while todo:
        rel = todo.pop()
        if rel not in closure_of_common:
            closure_of_common.add(rel)
            todo += imported_modules(rel)
    assert not {m for m in closure_of_common if m.startswith("stages/") and m not in ("stages/common.py", "stages/__init__.py")}
    assert "pipeline/rl/iql.py" not in import_closure("source")


@pytest.mark.parametrize("stage", ["source", "target", "labels"])
def test_reward_model_edits_do_not_rerun_data_collection_or_labels(stage):
    deps = stage_deps(dvc_stages((REPO / "dvc.yaml").read_text())[stage])
    for module in ("pipeline/reward/transformer.py", "pipeline/reward/train.py", "pipeline/reward/metrics.py",
                   "pipeline/reward/registry.py", "pipeline/reward/__init__.py", "pipeline/rl/iql.py"):
        assert not any(covers(d, module) for d in deps), f"{stage} reruns when {module} changes"
