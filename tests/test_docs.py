"""Docs checked against the code: the paths and decisions that README.md, every page of docs/
and every module cite exist, docs/tracking.md's metric keys are what a training iteration
emits, docs/cli.md's CLI synopsis is the parser's."""

from __future__ import annotations

import argparse
import ast
import io
import math
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = sorted((ROOT / "docs").glob("*.md"))  # the reference pages the README links
TRACKING = ROOT / "docs" / "tracking.md"
CLI_PAGE = ROOT / "docs" / "cli.md"
SOURCE_DIRS = ("cast_rllib", "benchmarks", "tests")
# A path with a folder and a file ending, e.g. docs/decisions.md or ../shared/notes/x.md.
PATH = re.compile(r"(?<![\w./\\-])((?:\.\./)*(?:[\w.-]+/)+[\w.-]*\w\.(?:md|py|yaml|yml|sh|toml|"
                  r"png|json|txt|cfg|csv)(?:\.gz)?)(?![\w/])")
DOCS = re.compile(r"(?<![\w./-])(docs/[\w./-]*\w)")
# Paths that name something outside this repository on purpose (an installed package's files,
# a run's outputs, a user's files).
FOREIGN = ("rllib/", "ray/", "mlflow/", "mpe2/", "torch/", "site-packages/", "reports/",
           "mlartifacts/", "cast_runs/", "STAS/")  # STAS/: the STAS code base's files


def _comment_text(path: Path) -> str:
    """A module's comments and docstrings."""
    source = path.read_text()
    parts = [tok.string for tok in tokenize.generate_tokens(io.StringIO(source).readline)
             if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source, str(path))):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                parts.append(doc)
    return "\n".join(parts)


def _cited_paths(text: str) -> set[str]:
    found = set(PATH.findall(text)) | set(DOCS.findall(text))
    return {p.rstrip(".") for p in found if not any(f in p for f in FOREIGN)}


def _exists(cited: str, where: Path) -> bool:
    return any((base / cited).exists() for base in (ROOT, where.parent))


def _documented_files() -> list[Path]:
    """README, the docs pages and every module of the package, the benchmarks and the tests
    (not this one, whose examples cite paths that do not exist)."""
    return [README, *PAGES] + [p for d in SOURCE_DIRS for p in sorted((ROOT / d).rglob("*.py"))
                               if p != Path(__file__).resolve()]


def test_readme_is_a_front_page_linking_every_docs_page() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    for page in PAGES:
        if page.name not in ("decisions.md", "research-log.md"):
            assert f"docs/{page.name}" in text, page.name


def test_every_cited_path_exists() -> None:
    missing = []
    for path in _documented_files():
        text = path.read_text() if path.suffix == ".md" else _comment_text(path)
        missing += [f"{path.relative_to(ROOT)}: {cited}" for cited in sorted(_cited_paths(text))
                    if not _exists(cited, path)]
    assert not missing, missing


def test_cited_decisions_exist() -> None:
    """A comment's ``decision "NAME"`` names a heading of docs/decisions.md."""
    headings = set(re.findall(r"^## (\S+)$", (ROOT / "docs/decisions.md").read_text(), re.M))
    cited = {}
    for path in _documented_files():
        text = path.read_text() if path.suffix == ".md" else _comment_text(path)
        for name in re.findall(r'decisions?\W{1,3}"([\w-]+)"', text):
            cited.setdefault(name, str(path.relative_to(ROOT)))
    assert {n: p for n, p in cited.items() if n not in headings} == {}


# ------------------------------------------------------------------ metric keys
def _readme_metric_keys() -> set[str]:
    text = TRACKING.read_text()
    start = text.index("the flat\nmetric keys (")
    end = text.index("). Episode returns", start)
    return set(re.findall(r"`((?:eval|train|decomposition|perf)/\w+)`", text[start:end]))


def test_readme_metric_keys_are_what_a_training_iteration_emits() -> None:
    """From a real (tiny) CAST run: a flat key counts as emitted only when the result holds the
    value it is made from (the connector's learner metric, the episodes' statistics)."""
    from ray.rllib.core import ALL_MODULES

    from cast_rllib.algorithms.metrics import flat_metrics
    from rllib_helpers import tiny_config

    config = tiny_config("cast", variant="nonlinear", seed=0,
                         redistribution={"warmup_episodes": 8, "fit_every": 1, "trans_steps": 5,
                                         "inv_steps": 5, "fit_batch_size": 32},
                         ppo={"evaluation_interval": 1, "evaluation_episodes": 2})
    algo = config.build_algo()
    try:
        for _ in range(2):  # the first fit is swapped in at the second iteration
            result = algo.train()
    finally:
        algo.stop()
    learner = result["learners"][ALL_MODULES]
    emitted = {key for key, value in flat_metrics(result).items()
               if (key in learner if key.startswith("decomposition/") else math.isfinite(value))}
    assert _readme_metric_keys() == emitted


# ------------------------------------------------------------------ CLI synopsis
def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _usage(name: str, parser: argparse.ArgumentParser, width: int = 96) -> str:
    """``cast-rllib NAME`` and its arguments, one bracketed item per optional flag, wrapped at
    ``width`` (continuation lines indented)."""
    items = ["cast-rllib", name]
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if not action.option_strings:
            items.append(action.metavar or action.dest.upper())
            continue
        flag = max(action.option_strings, key=len)
        if action.nargs == 0:
            item = flag
        else:
            meta = action.metavar or (
                "{" + ",".join(map(str, action.choices)) + "}" if action.choices
                else action.dest.upper())
            item = f"{flag} {meta}" + (" ..." if action.nargs in ("*", "+")
                                       or isinstance(action, argparse._AppendAction) else "")
        items.append(item if action.required else f"[{item}]")
    lines = [items[0]]
    for item in items[1:]:
        if len(lines[-1]) + 1 + len(item) > width:
            lines.append("    " + item)
        else:
            lines[-1] += " " + item
    return "\n".join(lines)


def cli_synopsis() -> str:
    """docs/cli.md's synopsis block as the parsers give it (print it to update the page)."""
    from cast_rllib.cli import build_parser

    return "\n".join(_usage(name, sub) for name, sub in _subparsers(build_parser()).items())


def _flags(line: str) -> tuple[str, set[str]]:
    words = line.split()
    return words[1], {w.strip("[]") for w in words[2:] if w.strip("[]").startswith("--")}


def _readme_synopsis() -> list[str]:
    text = CLI_PAGE.read_text()
    block = re.search(r"CLI synopsis.*?```text\n(.*?)```", text, re.S)
    assert block, "docs/cli.md has no CLI synopsis block"
    return re.sub(r"\n\s+", " ", block.group(1)).strip().splitlines()


def test_readme_cli_synopsis_is_the_parsers() -> None:
    """Every subcommand and every flag of the parser, and no other (compared as sets, so the
    order and the metavars may differ)."""
    readme = dict(_flags(line) for line in _readme_synopsis())
    parser = dict(_flags(line) for line in re.sub(r"\n\s+", " ", cli_synopsis()).splitlines())
    assert readme == parser


@pytest.mark.parametrize("text, cited", [
    ("see docs/decisions.md and ../shared/notes/x.md.", {"docs/decisions.md",
                                                          "../shared/notes/x.md"}),
    ("python benchmarks/decomposition.py --threads 1", {"benchmarks/decomposition.py"}),
    ("in /tmp/cast_learning/run.json or rllib/core/learner.py", set()),
])
def test_cited_paths_are_found(text: str, cited: set[str]) -> None:
    assert _cited_paths(text) == cited
