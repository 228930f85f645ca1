"""The README and the documentation site: the README's example runs, its links resolve, the site builds strictly."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def _ten_lines(text: str) -> str:
    return text.split("## Ten lines", 1)[1].split("```python", 1)[1].split("```", 1)[0]


def test_readme_example_runs():
    code = _ten_lines(README.read_text())
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["traj"].pos.shape == (500, 3)
    assert scope["final"].pos.shape == (4096, 3)
    assert float(scope["g"]) > 0  # more thrust coefficient: higher at the end


def test_readme_is_short_and_its_links_resolve():
    text = README.read_text()
    assert len(text.encode()) <= 10_000, "the README is the pitch, the commands, the example and links"
    links = re.findall(r"\]\(([^)#]+)\)", text)
    local = [l for l in links if not l.startswith("http")]
    assert local, "the README links to the documentation pages"
    for link in local:
        assert (ROOT / link).is_file(), link
    # The getting-started page carries the same ten lines (run above).
    assert _ten_lines((DOCS / "getting-started.md").read_text()) == _ten_lines(text)


def test_the_identification_how_to_stays_short():
    """The page most users need first: the three commands and what their output means, under 6 KB; the rest
    is in the reference it links to."""
    page = DOCS / "sysid-howto.md"
    assert len(page.read_bytes()) < 6_000
    text = page.read_text()
    for command in ("quadjax identify", "quadjax evaluate", "--each"):
        assert command in text, command
    assert "(sysid.md)" in text


def test_every_page_is_in_the_navigation():
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())

    def pages(nav):
        for item in nav:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            if isinstance(value, list):
                yield from pages(value)
            else:
                yield value

    listed = set(pages(config["nav"]))
    present = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert listed == present


def test_docs_build_strict(tmp_path):
    """``mkdocs build --strict``: a broken link or an API reference that does not resolve fails."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    api = (tmp_path / "site" / "reference" / "sysid" / "index.html").read_text()
    assert 'id="quadjax.sysid.identification.identify"' in api and 'id="quadjax.sysid.logs.euler_estimate"' in api
