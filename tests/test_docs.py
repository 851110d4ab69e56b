"""The documentation: the site builds with ``mkdocs build --strict`` (every link and anchor
checked), docs/model.md's parameter table matches ``jaxfilm.Params``, the benchmark page's
result blocks are what ``benchmarks/run_all.py`` writes from ``benchmarks/results``, and no
page points outside the repository."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import pytest

from jaxfilm.params import Params

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MODEL = DOCS / "model.md"


def _pages():
    """Every Markdown page of the repository's documentation (README included)."""
    return [ROOT / "README.md", ROOT / "notebooks" / "README.md", *sorted(DOCS.rglob("*.md"))]


@pytest.mark.skipif(any(importlib.util.find_spec(m) is None for m in
                        ("mkdocs", "material", "mkdocstrings_handlers.python", "mkdocs_jupyter")),
                    reason="the docs extra is not installed: pip install -e '.[docs]'")
def test_site_builds_strict(tmp_path):
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    for page in ("index.html", "getting-started/index.html", "model/index.html",
                 "cli/index.html", "benchmarks/index.html", "notebooks/index.html",
                 "notebooks/quickstart/index.html", "notebooks/fitting/index.html",
                 "notebooks/trajectory/index.html", "api/rollout/index.html",
                 "images/pbd_pareto.png"):
        assert (site / page).is_file(), page
    cli = (site / "cli" / "index.html").read_text()
    from jaxfilm.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name in sub.choices:
        assert f'id="jaxfilm-{name}"' in cli, f"jaxfilm {name} missing from the CLI page"
    api = (site / "api" / "rollout" / "index.html").read_text()
    assert 'id="jaxfilm.rollout.simulate"' in api


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:e[-+]?\d+)?", cell)]


def _param_rows() -> dict[str, list[str]]:
    """The rows of docs/model.md's parameter table: name -> [default, range, meaning]."""
    text = MODEL.read_text()
    section = text.split("\n## Parameters\n", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\|\s*`(\w+)`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = [c.strip() for c in m.group(2).split("|")]
    return rows


def test_every_parameter_in_model_doc():
    text = MODEL.read_text()
    rows = _param_rows()
    fields = dataclasses.fields(Params)
    missing = [f.name for f in fields if f.name not in text]
    assert not missing, f"docs/model.md does not mention {missing}"
    missing = [f.name for f in fields if f.name not in rows]
    assert not missing, f"docs/model.md's parameter table has no row for {missing}"
    for f in fields:
        default, rng = rows[f.name][0], rows[f.name][1]
        if f.metadata["kind"] is bool:
            assert default == str(f.default).lower(), (f.name, default)
            continue
        if f.metadata["kind"] is str:
            assert default.strip('`"') == f.default, (f.name, default)
            assert all(f'"{c}"' in rng for c in f.metadata["choices"]), (f.name, rng)
            continue
        assert any(abs(x - f.default) <= 1e-3 * max(abs(f.default), 1e-12)
                   for x in _numbers(default)), f"{f.name}: default {f.default} != {default!r}"
        lo, hi, lo_open, hi_open = f.metadata["range"]
        assert rng[0] == ("(" if lo_open else "[") and rng[-1] == (")" if hi_open else "]"), \
            f"{f.name}: range {rng!r}, want {'open' if lo_open else 'closed'} at {lo}, " \
            f"{'open' if hi_open else 'closed'} at {hi}"
        nums = _numbers(rng)
        for bound in (lo, hi):
            assert any(abs(x - bound) <= 1e-3 * max(abs(bound), 1e-12) for x in nums), \
                f"{f.name}: range {rng!r} lacks the bound {bound}"
    assert "### Tearing" in text


def test_benchmark_blocks_come_from_the_result_files(tmp_path):
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "benchmarks" / "run_all.py")
    run_all = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(run_all)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    page = tmp_path / "benchmarks.md"
    page.write_text(run_all.DOCS_PAGE.read_text())
    done = run_all.update_docs(page, run_all.RESULTS, list(run_all.BENCHMARKS))
    assert sorted(done) == sorted(run_all.BENCHMARKS)
    assert page.read_text() == run_all.DOCS_PAGE.read_text(), (
        "docs/benchmarks.md's result blocks differ from benchmarks/results: rerun the "
        "benchmark or benchmarks/run_all.py, do not edit the blocks")
    assert "<!-- results:" not in (ROOT / "README.md").read_text()


# links, images and paths that would reach outside the repository or into one machine
_OUTSIDE = re.compile(r"\.\./shared|shared/DESIGN|DESIGN\.md|/work/|/home/|/Users/|/root/|"
                      r"file://|[A-Za-z]:\\")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def test_no_links_outside_the_repository():
    config = [ROOT / "mkdocs.yml", *sorted((DOCS / "_hooks").glob("*.py"))]
    for path in _pages() + config:
        text = path.read_text()
        bad = _OUTSIDE.findall(text)
        assert not bad, f"{path.relative_to(ROOT)} refers outside the repository: {bad}"
    for path in _pages():
        for target in _LINK.findall(path.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue                      # a web address or an anchor on the page
            assert not target.startswith("/"), f"{path.relative_to(ROOT)}: absolute {target}"
            dest = (path.parent / target.split("#")[0]).resolve()
            if dest.is_relative_to(DOCS / "notebooks"):  # the site's hook maps it to notebooks/
                dest = ROOT / "notebooks" / dest.relative_to(DOCS / "notebooks")
            assert dest.is_relative_to(ROOT), f"{path.relative_to(ROOT)}: {target} leaves it"
            assert dest.exists(), f"{path.relative_to(ROOT)}: {target} does not exist"
