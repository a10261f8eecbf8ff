"""The README and the documentation site: length, no tracker numbers, navigation and links.

Everything but the last test runs without mkdocs; the last builds the site in strict mode when
mkdocs is installed (`pip install '.[docs]'`).
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
FIGURES = ROOT / "studies" / "figures"  # served as docs/figures/ by docs/hooks.py

TRACKER_NUMBER = re.compile(r"\bissues?\s+#?\d+|(?<![\w&/#])#\d+\b|\bstop\s+\d+\b", re.I)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _pages():
    return sorted(DOCS.rglob("*.md"))


def _prose(text):
    """The text without fenced code blocks or inline code, where links are not links."""
    text = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _nav():
    """The pages of mkdocs.yml's `nav` (read without a YAML library: every `.md` in the block)."""
    text = (ROOT / "mkdocs.yml").read_text()
    block = re.search(r"^nav:\n((?:[ \t]+.*\n?|\n)*)", text, re.M)
    assert block, "mkdocs.yml has no nav"
    return re.findall(r"^\s*-\s*(?:[^:\n]+:\s*)?(\S+\.md)\s*$", block.group(1), re.M)


def test_the_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= 250, f"README.md has {n} lines; move detail into docs/"


@pytest.mark.parametrize(
    "path", [README, ROOT / "CHANGELOG.md", ROOT / "CONTRIBUTING.md", *_pages()], ids=lambda p: str(p.relative_to(ROOT))
)
def test_no_tracker_numbers(path):
    assert path.exists(), path
    found = [m.group(0) for m in TRACKER_NUMBER.finditer(path.read_text())]
    assert not found, f"{path.relative_to(ROOT)} cites tracker numbers: {found}"


def test_every_nav_page_exists_and_every_page_is_in_the_nav():
    nav = _nav()
    assert "index.md" in nav and len(nav) > 20, nav
    missing = [p for p in nav if not (DOCS / p).is_file()]
    assert not missing, missing
    assert len(nav) == len(set(nav)), "a page is listed twice"
    unlisted = [str(p.relative_to(DOCS)) for p in _pages() if str(p.relative_to(DOCS)) not in nav]
    assert not unlisted, f"pages not in mkdocs.yml's nav: {unlisted}"


def _target(page: Path, link: str) -> Path:
    path = (page.parent / link).resolve()
    figures = (DOCS / "figures").resolve()
    if path.is_relative_to(figures):  # the study figures, added to the site by docs/hooks.py
        path = FIGURES / path.relative_to(figures)
    return path


@pytest.mark.parametrize("page", [README, *_pages()], ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    text = page.read_text()
    broken = []
    for link in LINK.findall(_prose(text)):
        if re.match(r"[a-z][a-z0-9+.-]*:", link, re.I) or link.startswith("#"):
            continue  # absolute URLs and anchors within the page
        target = _target(page, link.split("#")[0])
        if not target.exists():
            broken.append(link)
    assert not broken, f"{page.relative_to(ROOT)}: broken links {broken}"


def test_snippets_the_pages_include_exist_in_the_readme():
    readme = README.read_text()
    for page in _pages():
        for name in re.findall(r'^--8<-- "README\.md:([\w-]+)"', page.read_text(), re.M):
            assert f"[start:{name}]" in readme and f"[end:{name}]" in readme, (page, name)


def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings")
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (tmp_path / "site" / "reference" / "cli" / "index.html").read_text().count("dubins-jax sweep") > 0
    assert "vehicle.turn_radius" in (tmp_path / "site" / "reference" / "configuration" / "index.html").read_text()


def test_every_module_is_in_the_where_things_are_table():
    table = (DOCS / "reference" / "api" / "index.md").read_text().split("## Where things are", 1)[1]
    rows = table.splitlines()
    missing = []
    for path in sorted((ROOT / "dubins_jax").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        folder = path.parent.relative_to(ROOT).as_posix() + "/"
        listed = (
            f"`{rel}`" in table
            or f"`{folder}`" in table
            or any(f"`{folder}" in row and f"`{path.name}`" in row for row in rows)
        )
        if not listed:
            missing.append(rel)
    assert not missing, f"modules missing from docs/reference/api/index.md: {missing}"


def test_the_tests_the_docs_name_exist():
    """A page that says which test holds a promise names a test file and function that exist."""
    tests = ROOT / "tests"
    source = "\n".join(p.read_text() for p in tests.glob("*.py"))
    for page in [ROOT / "CONTRIBUTING.md", *_pages()]:
        text = page.read_text()
        for path in re.findall(r"tests/(test_\w+\.py)", text):
            assert (tests / path).exists(), (page.name, path)
        for name in re.findall(r"`(test_\w+?)_?(?:…)?`", text):
            assert f"def {name}" in source, (page.name, name)


def test_no_tracker_numbers_in_the_code_tests_or_studies():
    files = [
        *(ROOT / "dubins_jax").rglob("*.py"),
        *(ROOT / "tests").glob("*.py"),
        *(ROOT / "studies").glob("*.*"),
        ROOT / "pyproject.toml",
        ROOT / "mkdocs.yml",
        ROOT / ".ci" / "run",
    ]
    for path in files:
        if path.suffix in (".png", ".h5") or not path.is_file():
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if "TRACKER_NUMBER" not in line:
                assert not TRACKER_NUMBER.search(line), f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
