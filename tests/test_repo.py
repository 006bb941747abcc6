"""The repository speaks to its users: no dated history, nothing outside it, a README of two
screens, and links that resolve. Reads tracked files only (`git ls-files`)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
TEXT = (".py", ".md", ".sh", ".json", ".toml", ".ipynb", ".xml", ".txt", ".cfg", "")


def tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / f for f in out.splitlines() if Path(f).suffix in TEXT and (ROOT / f).is_file()]


def lines_matching(pattern: re.Pattern, allow: re.Pattern | None = None):
    for path in tracked():
        if path == Path(__file__).resolve():
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line) and not (allow and allow.search(line)):
                yield f"{path.relative_to(ROOT)}:{i}: {line.strip()[:120]}"


def test_no_file_names_a_session_of_work():
    # pytest's fixture scope is the one `session` of the code's own domain.
    hits = list(lines_matching(re.compile(r"\bsessions?\b", re.I),
                               re.compile(r'scope="session"')))
    assert not hits, "\n".join(hits)


def test_nothing_points_outside_the_repository():
    hits = list(lines_matching(re.compile(r"\.\./shared|shared/(DESIGN|STYLE|paper)")))
    assert not hits, "\n".join(hits)


def test_readme_fits_two_screens():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= 150, f"README.md has {n} lines (at most 150)"


def test_markdown_links_resolve():
    link = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")
    bad = []
    for path in tracked():
        if path.suffix != ".md":
            continue
        for target, _ in link.findall(path.read_text()):
            if re.match(r"[a-z]+:", target):   # http:, mailto:
                continue
            if not (path.parent / target).exists():
                bad.append(f"{path.relative_to(ROOT)}: {target}")
    assert not bad, "links to nothing:\n" + "\n".join(bad)
