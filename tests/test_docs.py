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
    page = html.unescape((site / "scenario" / "index.html").read_text(encoding="utf-8"))
    missing = sorted(k for k in keys if f"<code>{k}</code>" not in page)
    assert not missing, f"scenario keys missing from the reference: {missing}"
    # defaults and units come through (from the schema, not typed by hand)
    row = re.search(r"<code>plant\.h</code></td>\s*<td>(.*?)</td>\s*<td>(.*?)</td>\s*<td>(.*?)</td>", page, re.S)
    assert row is not None and row.group(2).strip() == "0.001" and row.group(3).strip() == "s"


def test_cli_reference_lists_every_command_and_option(site):
    import argparse

    from forcectl.cli.main import build_parser

    page = html.unescape((site / "cli" / "index.html").read_text(encoding="utf-8"))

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
    api = (site / "api" / "index.html").read_text(encoding="utf-8")
    for name in ("HybridObserverController", "load_scenario", "RigidContactPlant", "check_gains", "write_report"):
        assert name in api
    method = html.unescape((site / "method" / "index.html").read_text(encoding="utf-8"))
    for eq in ("(6)", "(9)", "(16)", "(19)", "(22)", "(25)", "(26)", "(37)", "(43)", "(44)"):
        assert eq in method
    robot = html.unescape((site / "robot" / "index.html").read_text(encoding="utf-8"))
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
