"""The docs tell the truth about the code they document.

- docs/scenarios.md documents exactly the keys the scenario loader accepts: every key of
  its tables is a key of the pydantic models of common/scenario.py, and every key of
  those models (the variants of a tagged table included: pattern kinds, start kinds,
  fault kinds) is in a table, with its allowed string values;
- docs/metrics.md documents exactly the keys a run writes to metrics.json: the general
  ones in "The metrics", each shipped controller's own in "The NAME controller's
  metrics" (a short in-process run of each makes one); the general ones are exactly
  the metric registry's (orchestrator/lab/metrics.py METRICS);
- no file of the repository points outside it (the design notes the project started
  from are not part of it);
- the repository paths, `fluidswarm` subcommands and Python imports the docs name exist;
- the module paths the docstrings of the repository's Python files name exist.

How the tables are read: a table whose first header cell is `key` (or `kind`, for the
kinds of a tagged table) belongs to the nearest heading above it that names a TOML
table in backticks (`[sph]`, `[[faults]]`) or reads "Top level". A key cell holds one or
more keys in backticks, optionally after a variant of a tagged table (`circle: `center``);
a key without a variant is one that every variant which has it shares. In a `kind`
table the second cell lists exactly the keys that kind takes.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
import pytest
from pydantic import BaseModel

from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator import cli

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
TOP_FOLDERS = ("api", "common", "agent", "fieldsvc", "orchestrator", "docker", "scenarios")
TOP_FOLDERS += ("tests",)
TOP_FOLDERS += ("benchmarks", "docs")
GENERATED = {"docker/wheels"}
"""Paths the docs name that a build makes (gitignored), not the repository."""
OUTSIDE = "../" + "shared"
"""The folder beside the checkout that the project's design notes came from."""

_CELL_SPLIT = re.compile(r"(?<!\\)\|")
_BACKTICKED = re.compile(r"`([A-Za-z_][A-Za-z0-9_.]*)`")
_QUOTED = re.compile(r'`"([^"`]+)"`')
_TOML_TABLE = re.compile(r"`\[\[?([A-Za-z_][A-Za-z0-9_.]*)\]\]?`")
_VARIANT = re.compile(r"^([a-z_]+):\s*(.*)$")


# --- reading markdown -------------------------------------------------------------------


def tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every table of a markdown text as (the headings above it, outermost first; its rows
    of cells, header row first, separator row dropped)."""
    found: list[tuple[list[str], list[list[str]]]] = []
    headings: list[str] = []
    rows: list[list[str]] = []
    fenced = False
    for line in [*text.splitlines(), ""]:
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and line.startswith("|"):
            cells = [c.strip() for c in _CELL_SPLIT.split(line.strip().strip("|"))]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                rows.append(cells)
            continue
        if rows:
            found.append((list(headings), rows))
            rows = []
        if not fenced and (m := re.match(r"^(#+)\s+(.*)$", line)):
            level = len(m.group(1))
            headings = [*headings[: level - 1], m.group(2)]
            headings += [""] * (level - len(headings))
    return found


def toml_table_of(headings: list[str]) -> str | None:
    """The TOML table a heading names ("" for the top level), nearest heading first."""
    for heading in reversed(headings):
        if m := _TOML_TABLE.search(heading):
            return m.group(1)
        if heading.strip().lower().startswith("top level"):
            return ""
        if heading:
            return None
    return None


def join(table: str, key: str) -> str:
    return f"{table}.{key}" if table else key


class DocumentedKeys:
    """What docs/scenarios.md says a scenario may contain."""

    def __init__(self, text: str) -> None:
        self.plain: dict[str, str] = {}  # "network.burst.loss_bad" -> its row
        self.variant: dict[str, str] = {}  # "pattern[circle].center" -> its row
        self.kinds: dict[str, dict[str, set[str]]] = {}  # "faults" -> kind -> its keys
        self.tag_values: dict[str, set[str]] = {}  # "pattern" -> {"circle", ...}
        self.tables: set[str] = set()
        for headings, rows in tables(text):
            table = toml_table_of(headings)
            if table is None or rows[0][0] not in ("key", "kind"):
                continue
            if table:
                self.tables.add(table)
            for cells in rows[1:]:
                row = " | ".join(cells)
                if rows[0][0] == "kind":
                    (tag,) = _BACKTICKED.findall(cells[0])
                    self.kinds.setdefault(table, {})[tag] = set(_BACKTICKED.findall(cells[1]))
                    continue
                m = _VARIANT.match(cells[0])
                variant, names = (m.group(1), m.group(2)) if m else (None, cells[0])
                keys = _BACKTICKED.findall(names)
                assert keys, f"docs/scenarios.md: no key in {cells[0]!r} ({table or 'top level'})"
                for key in keys:
                    if variant is None:
                        self.plain[join(table, key)] = row
                    else:
                        self.variant[f"{table}[{variant}].{key}"] = row
                    if key == "kind" and variant is None and (values := _QUOTED.findall(row)):
                        self.tag_values[table] = set(values)


def metric_keys(text: str, section: str = "The metrics") -> set[str]:
    """The keys of the tables of one section of docs/metrics.md."""
    keys: set[str] = set()
    for headings, rows in tables(text):
        if len(headings) >= 2 and headings[1] == section and rows[0][0] == "key":
            for cells in rows[1:]:
                keys.update(_BACKTICKED.findall(cells[0]))
    return keys


# --- what the loader accepts ------------------------------------------------------------


def models_in(tp: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation can hold (through Optional, unions, lists)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [tp]
    origin = get_origin(tp)
    if origin is Annotated:
        return models_in(get_args(tp)[0])
    if origin in (Union, types.UnionType, list, tuple, dict):
        return [m for arg in get_args(tp) for m in models_in(arg)]
    return []


def tag_field(variants: list[type[BaseModel]]) -> str | None:
    """The field whose Literal value tells the variants of a tagged union apart."""
    if len(variants) < 2:
        return None
    for name in variants[0].model_fields:
        if all(
            name in v.model_fields and get_origin(v.model_fields[name].annotation) is Literal
            for v in variants
        ):
            return name
    return None


def literal_strings(tp: Any) -> set[str]:
    """The string values of a Literal annotation (also inside Optional), else empty."""
    if get_origin(tp) is Literal:
        return {a for a in get_args(tp) if isinstance(a, str)}
    if get_origin(tp) in (Union, types.UnionType):
        return {s for arg in get_args(tp) for s in literal_strings(arg)}
    return set()


class AcceptedKeys:
    """Every key the scenario model accepts, as dotted paths; a tagged table's variant
    is written after it: `pattern[circle].center`, `faults[kill].robots`."""

    def __init__(self, model: type[BaseModel]) -> None:
        self.keys: set[str] = set()
        self.values: dict[str, set[str]] = {}  # key -> its allowed strings (Literal)
        self.tags: dict[str, set[str]] = {}  # tagged table -> its variants
        self._walk(model, "")

    def _walk(self, model: type[BaseModel], path: str) -> None:
        for name, info in model.model_fields.items():
            key = join(path, name)
            self.keys.add(key)
            variants = models_in(info.annotation)
            tag = tag_field(variants)
            if tag is not None:
                for v in variants:
                    (value,) = get_args(v.model_fields[tag].annotation)
                    self.tags.setdefault(key, set()).add(value)
                    self._walk(v, f"{key}[{value}]")
            elif variants:
                (sub,) = variants
                self._walk(sub, key)
            elif strings := literal_strings(info.annotation):
                self.values[key] = strings


def split_variant(key: str) -> tuple[str, str, str] | None:
    """ "pattern[circle].center" -> ("pattern", "circle", "center"); None without one."""
    m = re.fullmatch(r"(.*)\[([^\]]+)\]\.(.+)", key)
    return (m.group(1), m.group(2), m.group(3)) if m else None


@pytest.fixture(scope="module")
def documented() -> DocumentedKeys:
    return DocumentedKeys((DOCS / "scenarios.md").read_text())


@pytest.fixture(scope="module")
def accepted() -> AcceptedKeys:
    return AcceptedKeys(Scenario)


# --- (a) scenario keys ------------------------------------------------------------------


def test_every_documented_scenario_key_is_accepted(documented, accepted) -> None:
    wrong = []
    for key in documented.plain:
        table, _, last = key.rpartition(".")
        in_variants = [
            t for t in accepted.tags.get(table, ()) if f"{table}[{t}].{last}" in accepted.keys
        ]
        if key not in accepted.keys and not in_variants:
            wrong.append(key)
    wrong += [k for k in documented.variant if k not in accepted.keys]
    for table, kinds in documented.kinds.items():
        for kind, keys in kinds.items():
            wrong += [
                f"{table}[{kind}].{k}" for k in keys if f"{table}[{kind}].{k}" not in accepted.keys
            ]
    wrong += [t for t in documented.tables if t not in accepted.keys]
    assert not wrong, f"docs/scenarios.md documents keys the loader refuses: {sorted(wrong)}"


def test_every_accepted_scenario_key_is_documented(documented, accepted) -> None:
    missing = []
    for key in sorted(accepted.keys):
        parts = split_variant(key)
        if parts is None:
            ok = key in documented.plain or key in documented.tables
        else:
            table, kind, rest = parts
            ok = (
                key in documented.variant
                or join(table, rest) in documented.plain
                or rest in documented.kinds.get(table, {}).get(kind, ())
            )
        if not ok:
            missing.append(key)
    assert not missing, (
        f"keys the loader accepts that docs/scenarios.md does not document: {missing}"
    )


def test_the_kinds_of_every_tagged_table_are_documented_with_their_keys(
    documented, accepted
) -> None:
    for table, tags in accepted.tags.items():
        listed = documented.tag_values.get(table) or set(documented.kinds.get(table, {}))
        assert listed == tags, (
            f"docs/scenarios.md: {table}.kind lists {sorted(listed)}, the loader {sorted(tags)}"
        )
        used = {split_variant(k)[1] for k in documented.variant if split_variant(k)[0] == table}
        assert used <= tags, (
            f"docs/scenarios.md: {table} variants {sorted(used - tags)} do not exist"
        )
    for table, kinds in documented.kinds.items():
        for kind, keys in kinds.items():
            prefix = f"{table}[{kind}]."
            takes = {k[len(prefix) :] for k in accepted.keys if k.startswith(prefix)} - {"kind"}
            assert keys == takes, (
                f"docs/scenarios.md: {table} kind {kind} lists {sorted(keys)}, "
                f"the loader takes {sorted(takes)}"
            )


def test_allowed_values_are_documented(documented, accepted) -> None:
    for key, values in accepted.values.items():
        if key.rpartition(".")[2] == "kind":
            continue  # a tag: checked with the kinds
        parts = split_variant(key)
        row = documented.plain.get(key) or documented.variant.get(key)
        if row is None and parts is not None:
            row = documented.plain.get(join(parts[0], parts[2]))
        listed = set(_QUOTED.findall(row or ""))
        assert listed == values, (
            f"docs/scenarios.md: {key} lists {sorted(listed)}, the loader takes {sorted(values)}"
        )


# --- (b) metrics ------------------------------------------------------------------------


SHIPPED_RUNS = {
    "sph": ("fig3_circle_obstacle", {"time.duration": 2}),
    "consensus": ("consensus_grid", {"time.duration": 5}),
    "flocking": ("flocking_obstacles", {"time.duration": 2}),
}


@pytest.fixture(scope="module")
def metrics(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """metrics.json of a short run of each shipped controller, made in this process as
    `fluidswarm run` makes it (the sph controller's by the command itself)."""
    out = tmp_path_factory.mktemp("docs") / "fig3"
    argv = sys.argv[:]
    try:
        code = cli.main(
            [
                "run",
                str(ROOT / "scenarios" / "fig3_circle_obstacle.toml"),
                "--set",
                "time.duration=2",
                "--out",
                str(out),
                "--quiet",
            ]
        )
    finally:
        sys.argv[:] = argv
    assert code == 0
    import fluidswarm

    written = {"sph": json.loads((out / "metrics.json").read_text())}
    for name, (scenario, settings) in SHIPPED_RUNS.items():
        if name != "sph":
            written[name] = fluidswarm.run(scenario, set=settings).metrics
    return written


@pytest.mark.parametrize("controller", list(SHIPPED_RUNS))
def test_every_written_metric_is_documented(metrics, controller: str) -> None:
    text = (DOCS / "metrics.md").read_text()
    documented = metric_keys(text) | metric_keys(text, f"The {controller} controller's metrics")
    missing = sorted(set(metrics[controller]) - documented)
    assert not missing, f"metrics.json keys that docs/metrics.md does not document: {missing}"


@pytest.mark.parametrize("controller", list(SHIPPED_RUNS))
def test_every_documented_metric_is_written(metrics, controller: str) -> None:
    text = (DOCS / "metrics.md").read_text()
    documented = metric_keys(text) | metric_keys(text, f"The {controller} controller's metrics")
    absent = sorted(documented - set(metrics[controller]))
    assert not absent, f"docs/metrics.md documents metrics a run does not write: {absent}"


GENERAL_SECTIONS = ("The metrics", "Real-time runs only")
"""The sections of docs/metrics.md that document the general metrics of every run."""


def test_the_metric_registry_is_what_the_docs_document() -> None:
    """Every metric of orchestrator/lab/metrics.py METRICS has its row in docs/metrics.md, and every
    general metric documented there is declared once in METRICS."""
    from fluidswarm.orchestrator.lab.metrics import METRICS

    text = (DOCS / "metrics.md").read_text()
    documented = set().union(*(metric_keys(text, s) for s in GENERAL_SECTIONS))
    declared = [m.key for m in METRICS]
    assert len(declared) == len(set(declared)), "a metric declared twice in METRICS"
    assert sorted(set(declared) - documented) == [], "declared, not in docs/metrics.md"
    assert sorted(documented - set(declared)) == [], "in docs/metrics.md, not in METRICS"


@pytest.mark.parametrize("controller", list(SHIPPED_RUNS))
def test_every_general_metric_written_is_declared(metrics, controller: str) -> None:
    """What a run writes beside its controller's own metrics (and the adversaries'
    measures) is the registry's."""
    from fluidswarm.orchestrator.lab.metrics import BY_KEY

    text = (DOCS / "metrics.md").read_text()
    own = metric_keys(text, f"The {controller} controller's metrics") | {"honest", "adversaries"}
    assert sorted(set(metrics[controller]) - own - set(BY_KEY)) == []


# --- (c) nothing outside the repository -------------------------------------------------


def repository_files() -> list[Path]:
    """The files of the repository: tracked or new, not ignored."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout
        files = [ROOT / p for p in listed.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):  # not a checkout: every file
        skip = {".git", ".venv", ".venv-ci", "__pycache__", ".pytest_cache", ".ruff_cache"}
        files = [p for p in ROOT.rglob("*") if not skip & set(p.relative_to(ROOT).parts)]
    return [f for f in files if f.is_file()]


@pytest.mark.processes  # asks git which files are the repository's
def test_no_file_points_outside_the_repository() -> None:
    hits = []
    for path in repository_files():
        data = path.read_bytes()
        if b"\0" in data:
            continue  # binary
        for n, line in enumerate(data.decode(errors="replace").splitlines(), 1):
            if OUTSIDE in line:
                hits.append(f"{path.relative_to(ROOT)}:{n}")
    assert not hits, f"references to {OUTSIDE}, which is not in the repository: {hits}"


# --- (d) what the docs name exists ------------------------------------------------------


def doc_texts() -> dict[str, str]:
    files = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted(DOCS.glob("*.md"))]
    return {str(f.relative_to(ROOT)): f.read_text() for f in files}


def test_repository_paths_in_the_docs_exist() -> None:
    pattern = re.compile(rf"(?<![\w./<-])((?:{'|'.join(TOP_FOLDERS)})/[\w./*-]*[\w*])(?![\w<])")
    missing = []
    for name, text in doc_texts().items():
        for path in pattern.findall(text):
            if path in GENERATED or path.rstrip("/") in GENERATED:
                continue
            if "*" in path:
                ok = any(ROOT.glob(path))
            else:
                ok = (ROOT / path).exists()
            if not ok:
                missing.append(f"{name}: {path}")
    assert not missing, f"paths the docs name that are not in the repository: {missing}"


_DOCSTRING_PATH = re.compile(r"(?<![\w./<-])((?:[\w-]+/)+[\w-]+\.py)(?![\w/])")
"""A path with a folder, to a Python file, as a docstring writes it: from the repository
(orchestrator/sim/engine.py) or from a folder the file is in (inside orchestrator/, the
same path without its first folder)."""


def docstrings(path: Path) -> list[tuple[int, str]]:
    """Every docstring of a Python file (module, class, function, attribute: each string
    standing as a statement), with its line."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return [
        (node.lineno, node.value.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    ]


def test_module_paths_in_docstrings_exist() -> None:
    """A module path a docstring names is a file: of the repository, or of a folder the
    docstring's file is in (a module of orchestrator/lab/ may name its neighbours from
    orchestrator/)."""
    tops = ("api", "common", "agent", "fieldsvc", "orchestrator", "docker", "tests", "benchmarks")
    missing = []
    for top in tops:
        for f in sorted((ROOT / top).rglob("*.py")):
            bases = [d for d in f.parents if d == ROOT or ROOT in d.parents]
            for line, text in docstrings(f):
                for path in _DOCSTRING_PATH.findall(text):
                    if not any((base / path).is_file() for base in bases):
                        missing.append(f"{f.relative_to(ROOT)}:{line}: {path}")
    assert not missing, f"module paths docstrings name that do not exist: {missing}"


def test_the_module_table_lists_every_module() -> None:
    """docs/architecture.md's table names each module of the four packages (a newcomer
    reads the tree from it); `__init__.py` files only mark packages and are exempt."""
    table = (DOCS / "architecture.md").read_text()
    named = set(re.findall(r"^\| `([\w/]+\.py)` \|", table, flags=re.M))
    modules = {
        str(f.relative_to(ROOT))
        for top in ("agent", "common", "fieldsvc", "orchestrator")
        for f in (ROOT / top).rglob("*.py")
        if f.name != "__init__.py"
    }
    # Two __init__.py hold code of their own: the public API, the controllers' registry.
    modules |= {"api/__init__.py", "agent/controllers/__init__.py"}
    assert not modules - named, (
        f"modules docs/architecture.md does not list: {sorted(modules - named)}"
    )
    assert not named - modules, f"modules it lists that do not exist: {sorted(named - modules)}"


def code_in(text: str) -> list[str]:
    """The code of a markdown text: fenced and indented blocks, inline code spans."""
    fenced = re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.S | re.M)
    prose = re.sub(r"^```[a-z]*\n.*?^```", "", text, flags=re.S | re.M)
    indented = re.findall(r"^(?: {4}|\t)(.*)$", prose, flags=re.M)
    spans = [s.replace("\n", " ") for s in re.findall(r"`([^`]+)`", prose) if "\n\n" not in s]
    return fenced + indented + spans


def test_fluidswarm_subcommands_in_the_docs_exist() -> None:
    unknown = []
    for name, text in doc_texts().items():
        for code in code_in(text):
            for sub in re.findall(
                r"(?<!import )(?<!from )(?<![\w/-])fluidswarm ([a-z][a-z-]*)", code
            ):
                if sub not in cli.SUBCOMMANDS:
                    unknown.append(f"{name}: fluidswarm {sub}")
    assert not unknown, f"subcommands the docs name that `fluidswarm` does not have: {unknown}"


def test_python_imports_in_the_docs_work() -> None:
    failed = []
    for name, text in doc_texts().items():
        for block in re.findall(r"```python\n(.*?)```", text, flags=re.S):
            for line in block.splitlines():
                if re.match(r"(from \S+ )?import ", line):
                    try:
                        exec(line, {})
                    except ImportError as err:
                        failed.append(f"{name}: {line} ({err})")
    assert not failed, f"imports in the docs' examples that fail: {failed}"


# --- (e) the controller API's docs ------------------------------------------------------


def tutorial_files(text: str) -> dict[str, str]:
    """The files a doc's tutorial prints: each fenced block after `<!-- tutorial: NAME -->`."""
    return dict(re.findall(r"<!-- tutorial: (\S+) -->\n```[a-z]*\n(.*?)^```", text, re.S | re.M))


def test_the_controllers_tutorial_runs_as_printed(tmp_path: Path) -> None:
    import fluidswarm

    files = tutorial_files((DOCS / "controllers.md").read_text())
    assert set(files) == {"my_rendezvous.py", "rendezvous.toml"}
    for name, code in files.items():
        (tmp_path / name).write_text(code)
    code = files["my_rendezvous.py"]
    assert len([line for line in code.splitlines() if line.strip()]) <= 35  # "~30 lines"
    result = fluidswarm.run(tmp_path / "rendezvous.toml")
    assert result.metrics["controller"] == "Rendezvous"
    spread = [float(np.ptp(result.x[f], axis=0).max()) for f in (0, -1)]
    assert spread[1] < 0.5 * spread[0]  # they met
    assert result.metrics["final_components"] == 1
    heard = result.telemetry["neighbours"]
    assert heard[-1].mean() > heard[0].mean()  # closer together, more of them heard


def shipped_parameter_table(text: str, name: str) -> dict[str, str]:
    """The parameter table below a shipped controller's paragraph: name -> default cell."""
    start = text.index(f"**`{name}`**")
    rows = {}
    for line in text[start:].splitlines()[1:]:
        if line.startswith("**`"):
            break
        cells = (
            [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []
        )
        if len(cells) == 5 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells[2]
    return rows


@pytest.mark.parametrize(
    "name", ["consensus", "flocking", "resilient_consensus", "stubborn", "noise", "spoof"]
)
def test_the_shipped_controllers_parameters_are_their_declarations(name: str) -> None:
    from fluidswarm.agent import controllers

    cls = controllers.load(controllers.Spec(name))
    table = shipped_parameter_table((DOCS / "controllers.md").read_text(), name)
    assert table == {k: repr(p.default) for k, p in cls.params.items()}


def test_the_readme_s_python_example_runs(capsys: pytest.CaptureFixture) -> None:
    (block,) = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)[:1]
    exec(compile(block, "README.md", "exec"), {"__name__": "readme"})
    start, end, components = capsys.readouterr().out.split()
    assert float(end) < 1e-3 * float(start) and components == "1"  # they agreed, one group


# --- (f) options and messages the docs quote --------------------------------------------

GLOBAL_OPTIONS = {"--version", "--debug", "--help"}
"""`fluidswarm`'s own options (before the subcommand)."""


def parser_options(sub: str) -> set[str]:
    """The option strings of `fluidswarm SUB` (its module's configure, as cli builds it)."""
    import argparse
    import importlib

    parser = argparse.ArgumentParser(prog=f"fluidswarm {sub}")
    importlib.import_module(cli.SUBCOMMANDS[sub][0]).configure(parser)
    return {s for action in parser._actions for s in action.option_strings}


def documented_options() -> list[tuple[str, str, str]]:
    """(doc, subcommand, option) for every `--option` written after `fluidswarm SUB` in a
    doc's code (up to the end of that command: a line, `&&`, `;` or a pipe)."""
    found = []
    command = re.compile(
        r"(?<!import )(?<!from )(?<![\w/-])fluidswarm ((?:--\w[\w-]* )*)([a-z][a-z-]*)"
    )
    for name, text in doc_texts().items():
        for code in code_in(text):
            for line in re.split(r"\n|&&|;| \| ", code):
                hits = list(command.finditer(line))
                for i, m in enumerate(hits):
                    end = hits[i + 1].start() if i + 1 < len(hits) else len(line)
                    sub = m.group(2)
                    found += [(name, "", o) for o in m.group(1).split()]
                    if sub in cli.SUBCOMMANDS:
                        tail = line[m.end() : end]
                        found += [(name, sub, o) for o in re.findall(r"--[a-z][a-z0-9-]*", tail)]
    return found


def test_every_option_the_docs_write_exists_in_its_subcommand() -> None:
    known = {sub: parser_options(sub) for sub in cli.SUBCOMMANDS}
    found = documented_options()
    assert len(found) > 100  # the scan reads the docs
    wrong = sorted(
        {
            f"{name}: fluidswarm {sub} {option}"
            for name, sub, option in found
            if option not in (known[sub] | {"--help"} if sub else GLOBAL_OPTIONS)
        }
    )
    assert not wrong, f"options the docs write that the command does not have: {wrong}"


MESSAGE = re.compile(r"^fluidswarm ([a-z]+): ")
"""A line of a command's own output on stderr, as the docs quote it."""


def quoted_examples() -> list[tuple[str, list[str], list[str]]]:
    """(doc, argv, the stderr lines it shows) for every example in a code block: a line
    `$ fluidswarm ...` and the `fluidswarm SUB: ...` lines below it."""
    found: list[tuple[str, list[str], list[str]]] = []
    for name, text in doc_texts().items():
        fenced = re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.S | re.M)
        prose = re.sub(r"^```[a-z]*\n.*?^```", "", text, flags=re.S | re.M)
        indented = re.findall(r"(?:^(?: {4}).*\n?)+", prose, flags=re.M)
        for block in fenced + indented:
            current: tuple[str, list[str], list[str]] | None = None
            for raw in block.splitlines():
                line = raw.removeprefix("    ")
                if line.startswith("$ fluidswarm "):
                    current = (name, line.removeprefix("$ fluidswarm ").split(), [])
                    found.append(current)
                elif MESSAGE.match(line):
                    assert current is not None, (
                        f"{name}: a quoted message without the command that makes it "
                        f"(a `$ fluidswarm ...` line above it): {line}"
                    )
                    current[2].append(line)
    return found


def test_every_message_the_docs_quote_is_what_the_command_says(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each example is run (from the checkout, as the docs' paths are written) and every
    line it shows must be a line of its stderr, word for word."""
    monkeypatch.chdir(ROOT)
    examples = quoted_examples()
    assert len(examples) >= 8
    wrong = []
    for name, argv, shown in examples:
        assert argv[0] in ("validate", "sweep", "field"), f"{name}: only quick commands: {argv}"
        monkeypatch.setattr(sys, "argv", ["fluidswarm"])
        cli.main(argv)
        said = capsys.readouterr().err.splitlines()
        wrong += [f"{name}: {' '.join(argv)}:\n  {line}" for line in shown if line not in said]
    assert not wrong, "quoted messages the commands do not say:\n" + "\n".join(wrong)


INLINE_MESSAGE = re.compile(r"must be|unknown key|, got |is missing|did you mean|exceeds the")


def test_every_message_quoted_in_prose_is_one_an_example_of_that_page_says() -> None:
    said = {name: "\n".join(line for d, _, lines in quoted_examples() if d == name
                            for line in lines) for name in doc_texts()}  # fmt: skip
    wrong = []
    for name, text in doc_texts().items():
        prose = re.sub(r"^```[a-z]*\n.*?^```", "", text, flags=re.S | re.M)
        spans = [q.replace("\n", " ") for q in re.findall(r"`([^`]+)`", prose) if "\n\n" not in q]
        for quote in spans:
            if not INLINE_MESSAGE.search(quote) or quote.startswith(("pip ", "--")):
                continue
            if quote.removesuffix(" ...") not in said[name]:
                wrong.append(f"{name}: {quote}")
    assert not wrong, (
        f"messages quoted in prose that no `$ fluidswarm ...` example on the page says: {wrong}"
    )


@pytest.mark.processes
def test_the_readme_s_first_experiment_changes_the_loss_and_nothing_else(tmp_path: Path) -> None:
    """Its first two commands (copy the scenario, edit one key) as printed, in a shell."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## A first experiment.*?```bash\n(.*?)```", text, re.S).group(1)
    lines = block.splitlines()
    assert len(lines) == 5
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    for line in lines[:2]:
        done = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr
    from fluidswarm.common.scenario import load_scenario

    mine = load_scenario(tmp_path / "my_fig3.toml")
    shipped = load_scenario("fig3_circle_obstacle")
    assert (shipped.network.loss, mine.network.loss) == (0.0, 0.4)
    assert mine.model_copy(update={"network": shipped.network}) == shipped
