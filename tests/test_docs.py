"""The docs: the architecture page names every module, the README links every docs page, and the
snippets of the README and docs/ run.

Snippets: a fenced ``bash`` or ``python`` block right after a ``<!-- snippet: run -->`` line is
executed (bash with ``set -e`` in a scratch folder, ``REPO`` set to the checkout and the venv's
``bin/`` first on PATH; python in a subprocess); one after ``<!-- snippet: skip: REASON -->`` is not
(long runs, network, real assets: the reason says which); one after ``<!-- run-by-test: NAME -->``
is run by its page's own test (docs/export.md's by tests/pipelines/test_export.py). In docs/*.md, and
in README.md once it carries snippet markers, every bash/python block must have one of these, so a new
snippet is a decision.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
FENCE = re.compile(r"^```(\w*)\s*$")
MARK = re.compile(r"^<!-- (?:snippet: (run|skip: .+)|(run-by-test: .+)) -->\s*$")
LANGS = ("bash", "sh", "python")


def snippets(path: Path) -> list[tuple[int, str, str | None, str]]:
    """(line, language, marker or None, code) of every bash/python block of ``path``."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m and m.group(1):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            if m.group(1) in LANGS:
                prev = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
                mark = MARK.match(prev)
                kind = (mark.group(1) or mark.group(2)) if mark else None
                out.append((i + 1, m.group(1), kind, "\n".join(lines[i + 1 : j])))
            i = j
        i += 1
    return out


def _pages() -> list[Path]:
    return [REPO / "README.md", *sorted(DOCS.glob("*.md"))]


def _strict(path: Path) -> bool:
    return path.parent == DOCS or "<!-- snippet:" in path.read_text()


CASES = [
    pytest.param(page, line, lang, code, id=f"{page.relative_to(REPO)}:{line}")
    for page in _pages()
    for line, lang, mark, code in snippets(page)
    if mark == "run"
]


def test_every_strict_snippet_is_marked() -> None:
    unmarked = [
        f"{page.relative_to(REPO)}:{line}"
        for page in _pages()
        if _strict(page)
        for line, _, mark, _ in snippets(page)
        if mark is None
    ]
    assert unmarked == [], "mark each with <!-- snippet: run --> or <!-- snippet: skip: REASON -->"


@pytest.mark.parametrize(("page", "line", "lang", "code"), CASES)
def test_snippet_runs(page: Path, line: int, lang: str, code: str, tmp_path: Path) -> None:
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    env = {**os.environ, "REPO": str(REPO), "PATH": path}
    cmd = [sys.executable, "-c", code] if lang == "python" else ["bash", "-e", "-o", "pipefail", "-c", code]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    out = f"{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    assert res.returncode == 0, f"{page.name}:{line} exit {res.returncode}\n{out}"


def _modules() -> list[str]:
    return [
        str(p.relative_to(REPO))
        for pkg in ("hdtf3d", "pipelines")
        for p in sorted((REPO / pkg).rglob("*.py"))
        if "__pycache__" not in p.parts
    ]


def test_the_architecture_page_names_every_module() -> None:
    page = (DOCS / "architecture.md").read_text()
    missing = [m for m in _modules() if f"`{m}`" not in page]
    assert missing == [], "add them to docs/architecture.md (Modules)"


def test_the_readme_links_every_docs_page() -> None:
    readme = (REPO / "README.md").read_text()
    missing = [p.name for p in sorted(DOCS.glob("*.md")) if f"(docs/{p.name})" not in readme]
    assert missing == []
