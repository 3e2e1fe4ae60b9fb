"""The documentation: the MkDocs site builds strictly, its generated pages hold what the code holds, and a
broken link or a missing API reference fails the build. README and docs link only inside the repository."""
from __future__ import annotations

import html
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings")
if not (ROOT / "mkdocs.yml").is_file():  # pragma: no cover - an installed package without the repository
    pytest.skip("no mkdocs.yml beside the tests", allow_module_level=True)


def _mkdocs(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d",
                           str(site)], cwd=config.parent, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    proc = _mkdocs(ROOT / "mkdocs.yml", out)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def _schema_keys(schema: dict, node: dict, prefix: str, out: set[str]) -> None:
    """Dotted key paths of a JSON schema (pydantic's), resolving $ref, anyOf/oneOf and allOf."""
    defs = schema.get("$defs", {})

    def resolve(n: dict) -> list[dict]:
        if "$ref" in n:
            return resolve(defs[n["$ref"].split("/")[-1]])
        alts = n.get("anyOf") or n.get("oneOf") or n.get("allOf")
        if alts:
            return [r for a in alts for r in resolve(a)]
        return [n]

    for n in resolve(node):
        for name, sub in n.get("properties", {}).items():
            key = f"{prefix}{name}"
            out.add(key)
            _schema_keys(schema, sub, key + ".", out)


def test_scenario_reference_lists_every_schema_key(site):
    from forcectl.scenario import Scenario

    schema = Scenario.model_json_schema()
    keys: set[str] = set()
    _schema_keys(schema, schema, "", keys)
    assert {"controller.k_d", "plant.stiffness", "surface.normal", "sensors.force.noise"} <= keys
    page = html.unescape((site / "scenario.html").read_text(encoding="utf-8"))
    missing = sorted(k for k in keys if f"<code>{k}</code>" not in page)
    assert not missing, f"scenario keys missing from the reference: {missing}"
    # defaults and units come through (from the schema, not typed by hand)
    row = re.search(r"<code>plant\.h</code></td>\s*<td>(.*?)</td>\s*<td>(.*?)</td>\s*<td>(.*?)</td>", page, re.S)
    assert row is not None and row.group(2).strip() == "0.001" and row.group(3).strip() == "s"


def test_cli_reference_lists_every_command_and_option(site):
    import argparse

    from forcectl.cli.main import build_parser

    page = html.unescape((site / "cli.html").read_text(encoding="utf-8"))

    def walk(p: argparse.ArgumentParser, path: str):
        for a in p._actions:
            for opt in a.option_strings:
                assert opt in page, f"{path}: option {opt} missing"
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    assert f"{path} {name}" in page
                    walk(sp, f"{path} {name}")

    walk(build_parser(), "forcectl")


def test_api_and_method_pages(site):
    api = (site / "api.html").read_text(encoding="utf-8")
    for name in ("HybridObserverController", "load_scenario", "RigidContactPlant", "check_gains", "write_report"):
        assert name in api
    method = html.unescape((site / "method.html").read_text(encoding="utf-8"))
    for eq in ("(6)", "(9)", "(16)", "(19)", "(22)", "(25)", "(26)", "(37)", "(43)", "(44)"):
        assert eq in method
    robot = html.unescape(re.sub(r"<[^>]+>", "", (site / "robot.html").read_text(encoding="utf-8")))  # Pygments spans
    yaml_text = (ROOT / "src" / "forcectl" / "robots" / "a465_3dof.yaml").read_text(encoding="utf-8")
    assert "encoder_resolution: 1.571e-5" in yaml_text and "encoder_resolution: 1.571e-5" in robot


def _tiny_site(tmp_path: Path, page: str, plugins: str = "") -> subprocess.CompletedProcess:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# home\n\n" + page)
    (tmp_path / "mkdocs.yml").write_text(f"site_name: t\nstrict: true\n{plugins}")
    return _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site")


def test_a_broken_link_fails_the_build(tmp_path):
    proc = _tiny_site(tmp_path, "see [nowhere](missing.md)\n")
    assert proc.returncode != 0 and "missing.md" in proc.stderr


def test_a_missing_api_reference_fails_the_build(tmp_path):
    plugins = "plugins:\n  - mkdocstrings:\n      handlers:\n        python:\n          paths: [" + \
              str(ROOT / "src") + "]\n"
    proc = _tiny_site(tmp_path, "::: forcectl.no_such_module\n", plugins)
    assert proc.returncode != 0 and "no_such_module" in proc.stderr


_LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("doc", ["README.md"] + sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")))
def test_links_stay_inside_the_repository(doc):
    path = ROOT / doc
    text = path.read_text(encoding="utf-8")
    assert "../shared" not in text and "/work/" not in text and "/tmp/" not in text
    for target in _LINK.findall(text):
        if target.startswith(("http://", "https://", "mailto:")):
            pytest.fail(f"{doc}: external link {target}")
        if target.startswith("#"):
            continue
        file = (path.parent / target.split("#")[0]).resolve()
        assert file.is_relative_to(ROOT), f"{doc}: {target} points outside the repository"
        assert file.exists(), f"{doc}: {target} does not exist"


def test_every_scenario_key_has_a_description():
    """The generated reference shows each key's description: a key added without one would be a blank row."""
    from forcectl.cli.docgen import scenario_keys

    blank = sorted({k for k, _tag, info in scenario_keys() if not info.description and not k.endswith(".type")})
    assert not blank, f"scenario keys without Field(description=...) in forcectl/scenario.py: {blank}"


# --------------------------------------------------------------------------- the built site as a reader sees it
class _Page:
    """What a reader sees of one built page: the prose outside code, the ordered lists, the headings, and the
    scripts and stylesheets it loads."""

    def __init__(self, text: str) -> None:
        from html.parser import HTMLParser

        self.prose: list[str] = []
        self.lists: list[int] = []  # items per <ol>
        self.h1 = 0
        self.external: list[str] = []
        page = self

        class P(HTMLParser):
            code = 0
            ols: list[int] = []

            def handle_starttag(self, tag, attrs):
                a = dict(attrs)
                if tag in ("pre", "code", "script", "style"):
                    self.code += 1
                elif tag == "ol":
                    self.ols.append(0)
                elif tag == "li" and self.ols:
                    self.ols[-1] += 1
                elif tag == "h1":
                    page.h1 += 1
                url = a.get("src") if tag in ("script", "img", "iframe") else a.get("href") if tag == "link" else None
                if url and re.match(r"^(https?:)?//", url):
                    page.external.append(url)

            def handle_endtag(self, tag):
                if tag in ("pre", "code", "script", "style"):
                    self.code -= 1
                elif tag == "ol" and self.ols:
                    page.lists.append(self.ols.pop())

            def handle_data(self, data):
                if not self.code:
                    page.prose.append(data)

        P().feed(text)

    def problems(self) -> list[str]:
        out = []
        prose = "".join(self.prose)
        if "```" in prose or "~~~" in prose:
            out.append("a literal code fence in the text")
        if any(n == 1 for n in self.lists):
            out.append(f"a numbered list cut into one-item lists ({self.lists})")
        if self.h1 != 1:
            out.append(f"{self.h1} top-level headings (a '#' comment outside a code block becomes one)")
        if self.external:
            out.append(f"loads from the network: {self.external}")
        return out


def test_the_page_checker_sees_each_fault():
    good = "<h1>t</h1><ol><li>a</li><li>b<pre><code>```x```</code></pre></li></ol>"
    assert _Page(good).problems() == []
    assert _Page("<h1>t</h1><p>```bash</p>").problems() == ["a literal code fence in the text"]
    assert _Page("<h1>t</h1><ol><li>a</li></ol><pre>x</pre><ol><li>b</li></ol>").problems()[0].startswith(
        "a numbered list cut")
    assert "2 top-level headings" in _Page("<h1>t</h1><h1>edit: robot</h1>").problems()[0]
    assert "network" in _Page('<h1>t</h1><script src="https://cdn.example/x.js"></script>').problems()[0]


def test_every_built_page_renders_as_written(site):
    pages = sorted(p for p in site.rglob("*.html") if p.name not in ("404.html", "search.html"))
    assert len(pages) >= 12
    bad = {str(p.relative_to(site)): pr for p in pages if (pr := _Page(p.read_text(encoding="utf-8")).problems())}
    assert not bad, bad


def test_every_docs_page_is_in_the_navigation():
    import yaml

    cfg = yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=yaml.BaseLoader)

    def leaves(node):
        if isinstance(node, dict):
            for v in node.values():
                yield from leaves(v)
        elif isinstance(node, list):
            for v in node:
                yield from leaves(v)
        else:
            yield node

    nav = set(leaves(cfg["nav"]))
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert pages - nav == set() and nav - pages == set()


def test_the_site_opens_from_disk(site):
    """One file per page (no folder/index.html links), and the home page says how to serve the site for search."""
    assert (site / "howto" / "my-robot.html").is_file() and not (site / "howto" / "my-robot").exists()
    home = html.unescape((site / "index.html").read_text(encoding="utf-8"))
    assert 'href="howto/my-robot.html"' in home
    assert "python -m http.server" in home


def test_generated_tables_hold_the_registry(site):
    from forcectl.model.robot import PARAMETER_KEYS, builtin_robots
    from forcectl.scenario import COMPARE_ENTRIES

    robot = html.unescape((site / "robot.html").read_text(encoding="utf-8"))
    for key in PARAMETER_KEYS:
        assert f"<code>{key}</code>" in robot, key
    for name in builtin_robots():
        assert f"<code>{name}</code>" in robot, name
    compare = html.unescape((site / "howto" / "compare.html").read_text(encoding="utf-8"))
    for entry in COMPARE_ENTRIES:
        assert f"<code>{entry}</code>" in compare, entry
