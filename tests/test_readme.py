"""README.md's and docs/testing.md's code runs, and the documentation's relative links resolve.

Every ```python block of README.md and of docs/testing.md is executed on its own, in a fresh
namespace (no block depends on another, so each must be self-contained), in the order it
appears; a block that raises (a failed ``assert`` included) fails its test. The blocks use small
synthetic data, so the whole module runs in a few seconds.

Every relative link (``[text](path)`` or ``![alt](path)``) in README.md and docs/*.md must name
a file or folder that exists, resolved from the linking file's folder, and an ``#anchor`` into a
markdown file must name one of its headings; web links are not checked.
"""
from __future__ import annotations

import linecache
import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

_BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def python_blocks(text):
    """(line number, source) of every ```python block of a markdown text."""
    return [(text.count("\n", 0, m.start()) + 2, m.group(1)) for m in _BLOCK.finditer(text)]


TESTING = ROOT / "docs" / "testing.md"
BLOCKS = python_blocks(README.read_text(encoding="utf-8"))
TESTING_BLOCKS = python_blocks(TESTING.read_text(encoding="utf-8"))


def _run_block(name, source):
    linecache.cache[name] = (len(source), None, source.splitlines(True), name)  # tracebacks show the line
    with torch.random.fork_rng():  # a block's torch.manual_seed does not leak into other tests
        exec(compile(source, name, "exec"), {"__name__": "readme_block"})


def test_readme_has_python_blocks():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("line,source", [pytest.param(l, s, id=f"line{l}") for l, s in BLOCKS])
def test_readme_block_runs(line, source):
    _run_block(f"README.md, block at line {line}", source)


def test_testing_doc_has_python_blocks():
    assert len(TESTING_BLOCKS) >= 6


@pytest.mark.parametrize("line,source", [pytest.param(l, s, id=f"line{l}") for l, s in TESTING_BLOCKS])
def test_testing_doc_block_runs(line, source):
    _run_block(f"docs/testing.md, block at line {line}", source)


def test_readme_install_commands():
    """The install commands CI and users copy: kept verbatim."""
    text = README.read_text(encoding="utf-8")
    for cmd in (
        "pip install -e . --no-build-isolation",
        'pip install setuptools torch ninja && pip install -e ".[examples]" --no-build-isolation '
        "&& python examples/homography_refinement.py",
        'pip install setuptools torch ninja && pip install -e ".[test]" --no-build-isolation '
        "&& python -m pytest -q tests",
    ):
        assert f"\n{cmd}\n" in text, cmd


def _markdown_files():
    return [README] + sorted((ROOT / "docs").glob("*.md"))


def _strip_code(text):
    text = re.sub(r"^```.*?^```[ \t]*$", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _relative_links(path):
    """(file part, anchor or None) of every relative link of a markdown file; links inside code
    spans and code blocks are not links."""
    for target in _LINK.findall(_strip_code(path.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):
            continue
        file, _, anchor = target.partition("#")
        yield file, anchor or None


def _anchors(path):
    """GitHub's heading anchors of a markdown file: lower case, punctuation dropped, spaces to
    hyphens, repeated headings numbered."""
    text = re.sub(r"^```.*?^```[ \t]*$", "", path.read_text(encoding="utf-8"), flags=re.S | re.M)
    seen, out = {}, set()
    for heading in re.findall(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


@pytest.mark.parametrize("path", [pytest.param(p, id=str(p.relative_to(ROOT))) for p in _markdown_files()])
def test_relative_links_exist(path):
    """Every relative link names an existing file, and an anchor into a markdown file names one of
    its headings."""
    bad = []
    for file, anchor in _relative_links(path):
        target = (path.parent / file) if file else path
        if not target.exists():
            bad.append(f"{file}: no such file")
        elif anchor and target.suffix == ".md" and anchor not in _anchors(target):
            bad.append(f"{file}#{anchor}: no such heading")
    assert not bad, f"{path.relative_to(ROOT)} has broken links: {bad}"
