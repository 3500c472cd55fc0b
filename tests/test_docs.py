"""The README and the documentation: every code block runs, the site builds, nothing is left out.

Each fenced block says what it is: ``python`` and ``sh`` blocks run, in order, in one
scratch folder per page that holds the repository's ``examples`` and an ``out`` folder;
``json`` blocks parse; ``text`` blocks are shown only. A ``python`` or ``sh`` block right
after a line ``<!-- not run: REASON -->`` is skipped for that reason.
"""

from __future__ import annotations

import builtins
import importlib.util
import inspect
import json
import os
import re
import subprocess
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

import torchphong as tp
import torchphong.export

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LANGUAGES = ("python", "sh", "json", "text")
NOT_RUN = re.compile(r"<!-- not run: (?P<reason>.*\S) -->$")


@dataclass(frozen=True)
class Block:
    """One fenced block of a page: its language, first line number, text and why it is not run."""

    language: str
    line: int
    code: str
    not_run: str | None


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of ``page``, in order."""
    found, lines = [], page.read_text().splitlines()
    i = 0
    while i < len(lines):
        fence = re.match(r"^```(\S*)\s*$", lines[i])
        if not fence:
            i += 1
            continue
        start = i
        i += 1
        while not lines[i].startswith("```"):
            i += 1
        before = next((line for line in reversed(lines[:start]) if line.strip()), "")
        reason = NOT_RUN.match(before.strip())
        found.append(Block(fence.group(1), start + 1, "\n".join(lines[start + 1:i]) + "\n",
                           reason.group("reason") if reason else None))
        i += 1
    return found


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    """A folder like the repository's top for a page's blocks: ``examples`` and ``out``."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run_sh(code: str, where: str) -> None:
    environment = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", code], capture_output=True, text=True, env=environment)
    assert done.returncode == 0, f"{where} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"


@pytest.mark.parametrize("page", PAGES, ids=[str(page.relative_to(ROOT)) for page in PAGES])
def test_every_block_of_the_page_runs(page, scratch):
    for block in blocks(page):
        where = f"{page.relative_to(ROOT)}:{block.line}"
        assert block.language in LANGUAGES, f"{where}: say what the block is ({', '.join(LANGUAGES)})"
        if block.language == "json":
            json.loads(block.code)
        elif block.language in ("python", "sh") and block.not_run is None:
            if block.language == "python":
                exec(compile(block.code, where, "exec"), {"__name__": "__docs__"})  # noqa: S102 - our own docs
            else:
                run_sh(block.code, where)


def test_the_pages_have_runnable_examples():
    """The pages that teach by example keep their examples running (none quietly turned off)."""
    for name in ("README.md", "index.md", "gbuffer-file.md", "lights-file.md", "onnx.md", "datasets.md",
                 "inverse-rendering.md", "api.md"):
        page = ROOT / name if name == "README.md" else ROOT / "docs" / name
        assert any(b.language in ("python", "sh") and b.not_run is None for b in blocks(page)), name


def test_readme_is_the_first_hour():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 400
    assert sum(b.language == "python" and b.not_run is None for b in blocks(ROOT / "README.md")) >= 3


def test_no_page_cites_a_document_outside_the_project():
    for path in [*PAGES, *sorted((ROOT / "torchphong").glob("*.py")), *sorted((ROOT / "export").glob("*.py"))]:
        assert "CONTRACT" not in path.read_text(), path


def test_the_development_page_names_every_module_and_example():
    layout = (ROOT / "docs" / "development.md").read_text()
    files = [*(ROOT / "torchphong").glob("*.py"), *(ROOT / "export").glob("*.py"), *(ROOT / "examples").glob("*.py")]
    unnamed = [path.name for path in files if path.name != "__init__.py" and path.name not in layout]
    assert not unnamed, unnamed


def test_api_reference_covers_every_public_name():
    reference = (ROOT / "docs" / "api.md").read_text()
    documented = set(re.findall(r"^::: torchphong\.(\w+)", reference, flags=re.M))
    assert set(tp.__all__) <= documented, set(tp.__all__) - documented
    # Under the name users import them by (docs/package_dirs.py), each by its own directive.
    exported = set(re.findall(r"^::: torchphong\.export\.(?:\w+\.)?(\w+)$", reference, flags=re.M))
    assert set(torchphong.export.__all__) <= exported, set(torchphong.export.__all__) - exported


def test_every_parameter_of_a_public_entry_is_documented_on_its_own():
    """Each parameter of a public function or class (its constructor's, inherited too) has its
    own entry in the docstring's Args (or, for a dataclass, Attributes) as mkdocstrings
    parses it: none missing, none squeezed into another's line ("near, far: ...")."""
    griffe = pytest.importorskip("griffe")
    spec = importlib.util.spec_from_file_location("package_dirs", ROOT / "docs" / "package_dirs.py")
    package_dirs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(package_dirs)
    loader = griffe.GriffeLoader(search_paths=[str(ROOT)], docstring_parser=griffe.Parser.google,
                                 extensions=griffe.load_extensions(package_dirs.PackageDirs()))
    loader.load("torchphong")
    loader.resolve_aliases(implicit=False)

    def documented(obj) -> set[str] | None:
        sections = obj.docstring.parse(griffe.Parser.google) if obj.docstring else []
        named = [s for s in sections if s.kind.value in ("parameters", "other parameters", "attributes")]
        return {item.name for section in named for item in section.value} if named else None

    undocumented = {}
    for module, names in ((tp, tp.__all__), (torchphong.export, torchphong.export.__all__)):
        for name in names:
            entry = getattr(module, name)
            if not callable(entry) or (isinstance(entry, type) and issubclass(entry, BaseException)):
                continue
            parameters = [p.name for p in inspect.signature(entry).parameters.values()
                          if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
            found = loader.modules_collection[f"{entry.__module__}.{entry.__qualname__}"]
            names_documented = documented(found)
            if names_documented is None and isinstance(entry, type) and "__init__" in found.all_members:
                names_documented = documented(found.all_members["__init__"])
            missing = set(parameters) - (names_documented or set())
            if missing:
                undocumented[name] = sorted(missing)
    assert not undocumented, undocumented


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    published = {"TORCHPHONG_SITE_URL": "https://docs.example.org/torchphong/",
                 "TORCHPHONG_REPO_URL": "https://code.example.org/torchphong"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, env={**os.environ, **published})
    assert done.returncode == 0, done.stderr
    site = tmp_path / "site"
    assert (site / "api" / "index.html").is_file()
    pages = {path.relative_to(site): path.read_text() for path in site.rglob("*.html")}
    # Where it is published: the sitemap lists every page there, and every page links the code.
    listed = set(re.findall(r"<loc>(.*?)</loc>", (site / "sitemap.xml").read_text()))
    assert listed == {published["TORCHPHONG_SITE_URL"] + str(page.parent).removeprefix(".") + "/" * (page.parent != Path("."))
                      for page in pages if page.name == "index.html"}
    assert all(f'href="{published["TORCHPHONG_REPO_URL"]}"' in html for page, html in pages.items())
    assert not (site / "package_dirs.py").exists()
    # Fonts, scripts, styles fetched from elsewhere (a canonical link names the page's address, fetches nothing).
    external = re.compile(r'<(?:script|link)\b(?![^>]*rel="canonical")[^>]*\b(?:src|href)="(?:https?:)?//')
    assert not [page for page, html in pages.items() if external.search(html)], "a page requests outside the site"
    assert not [page for page, html in pages.items() if re.search(r"/(?:work|tmp|home|root)/", html)]  # no machine's paths
    text = {page: re.sub(r"<[^>]+>", "", re.sub(r"<script\b.*?</script>", "", html, flags=re.S))
            for page, html in pages.items()}  # what a reader sees
    process_words = re.compile(r"this tree|(?:earlier|a previous|the) revision|slow spell|the tests run|pip finds no",
                               flags=re.I)  # words of the developers' work, not the user's
    assert not [(page, m.group(0)) for page, words in text.items() for m in process_words.finditer(words)]
    revision = re.compile(r"(?<![\w.])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}(?![\w+\-.])")  # ad85e6d
    assert not [(page, m.group(0)) for page, words in text.items() for m in revision.finditer(words)]
    raw_roles = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj|math):(?=\S)")
    assert not [page for page, words in text.items() if raw_roles.search(words)], "a Sphinx role shown as written"
    unresolved = re.compile(r"\]\[(?:[A-Za-z_][\w.]*)?\]")  # a cross-reference that found no object
    assert not [(page, m.group(0)) for page, words in text.items() for m in unresolved.finditer(words)]
    assert pages[Path("api/index.html")].count('class="doc doc-heading"') > 100  # the API page was rendered
    assert pages[Path("api/index.html")].count('class="autorefs autorefs-internal"') >= 50  # and links
    api_text = text[Path("api/index.html")]
    assert len(re.findall(r"docs/[\w-]+\.md", api_text)) == pages[Path("api/index.html")].count(">docs/")  # links
    primary = [line.split()[0] for line in _inventory(site / "objects.inv") if line.split()[2] == "1"]
    for name in tp.__all__:  # each public name has one entry: its own, not its module's
        entries = [entry for entry in primary if entry.split(".")[-1] == name and entry.count(".") <= 2]
        assert len(entries) == 1, (name, entries)
    for name in torchphong.export.__all__:  # under torchphong.export, as imported
        entries = [entry for entry in primary if entry.split(".")[-1] == name and entry.startswith("torchphong.export.")]
        assert len(entries) == 1, (name, entries)
    assert not [entry for entry in primary if entry.startswith("export.")]
    # A base class shown is one a reader can look up: documented here, or torch's or Python's.
    bases = re.findall(r'class="doc doc-class-bases">\s*Bases:(.*?)</p>', pages[Path("api/index.html")], flags=re.S)
    shown = {name for html in bases for name in re.findall(r"\w+", re.sub(r"<[^>]+>", " ", html))}
    documented = {entry.split(".")[-1] for entry in primary}
    assert shown and not {name for name in shown if name not in documented
                          and not hasattr(torch.nn, name) and not hasattr(torch.utils.data, name)
                          and not hasattr(torch.utils._python_dispatch, name) and not hasattr(builtins, name)}, shown
    separator = json.loads((site / "search" / "search_index.json").read_text())["config"]["separator"]
    # Search finds a qualified name by its last part: a query is split as the pages are.
    assert re.split(separator, "tp.InputError")[1:] == re.split(separator, "InputError")


def _inventory(path: Path) -> list[str]:
    """The object lines of a Sphinx inventory (``objects.inv``): ``name domain:role priority uri name``."""
    header_and_body = path.read_bytes().split(b"\n", 4)
    return zlib.decompress(header_and_body[4]).decode().splitlines()


#: The pages that may quote the benchmarks page's measurements: all but that page.
QUOTING = [page for page in PAGES if page.name != "benchmarks.md"]
#: A measurement quoted with a unit, and the numbers on the benchmarks page it may quote:
#: those printed with the same unit or in a table's cell (whose column names the unit),
#: seconds also in milliseconds.
NUMBER = r"(?<![\d.])(\d+(?:\.\d+)?)"
QUOTE = re.compile(NUMBER + r"\s?(ms|s|x|MB|frames/s)\b")


def _measured(page: str) -> dict[str, list[float]]:
    with_unit = {unit: [float(n) for n in re.findall(NUMBER + r"\s?" + unit + r"\b", page)]
                 for unit in ("ms", "s", "x")}
    cells = [float(n) for n in re.findall(r"\|\s*" + NUMBER + r"(?=[\s(|])", page)]
    return {"x": with_unit["x"] + cells, "ms": with_unit["ms"] + cells + [1000 * v for v in with_unit["s"] + cells
                                                                       if v < 10],
            "s": with_unit["s"] + cells, "MB": cells, "frames/s": cells}


def test_every_quoted_measurement_is_on_the_benchmarks_page():
    """Each time, ratio, rate or size that the README or a documentation page quotes is one of
    the benchmarks page's numbers of its kind (`_measured`), as printed or rounded: no
    figure there is left over from an earlier run, or measured somewhere else."""
    measured = _measured((ROOT / "docs" / "benchmarks.md").read_text())

    def on_the_page(quoted: str, unit: str) -> bool:
        value, digits = float(quoted), len(quoted.split(".")[1]) if "." in quoted else 0
        # Rounded to the quoted digits, or to two significant figures (14 for 13.8).
        return any(round(c, digits) == value or float(f"{c:.2g}") == value for c in measured[unit])

    quoting = {page.relative_to(ROOT): QUOTE.findall(page.read_text()) for page in QUOTING}
    assert quoting[Path("README.md")] and quoting[Path("docs/comparison.md")]  # the check has figures to check
    stale = {name: [f"{number} {unit}" for number, unit in quotes if not on_the_page(number, unit)]
             for name, quotes in quoting.items()}
    assert not any(stale.values()), f"figures the benchmarks page does not have: {stale}"
