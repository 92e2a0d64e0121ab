"""The documentation site builds, and its generated references cover the code.

The configuration and CLI reference pages are generated at build time (docs/hooks/reference.py,
mkdocs-click); these tests build the site once and check that the configuration reference names
every key of the shipped profile and the CLI reference every command and option, so a key or
option added without reaching the docs fails here.
"""

from __future__ import annotations

import html
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import click
import pytest

pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[docs]'; make docs does)")
pytest.importorskip("material", reason="mkdocs-material is not installed (pip install -e '.[docs]')")
pytest.importorskip("mkdocs_click", reason="mkdocs-click is not installed (pip install -e '.[docs]')")

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "src" / "arenaloc" / "profiles" / "default.toml"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site built with --strict into a temporary folder (warnings are errors)."""
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d", str(out)],
                          cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def _text(page: Path) -> str:
    """A page's HTML with the tags dropped and entities decoded, as a reader sees it."""
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text()))


def _profile_keys(table: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys of a TOML table; the keys of an array of tables as ``name[].key``."""
    keys = []
    for name, value in table.items():
        if isinstance(value, dict):
            keys += _profile_keys(value, f"{prefix}{name}.")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                keys += _profile_keys(item, f"{prefix}{name}[].")
        else:
            keys.append(f"{prefix}{name}")
    return sorted(set(keys))


def test_config_reference_names_every_key_of_the_default_profile(site: Path) -> None:
    text = _text(site / "reference" / "config" / "index.html")
    keys = _profile_keys(tomllib.loads(PROFILE.read_text()))
    assert len(keys) > 50  # the profile is complete: a handful would mean it was not read
    missing = [k for k in keys if k not in text]
    assert not missing, f"config reference lacks {missing}"


def test_config_reference_gives_bounds_and_profile_values(site: Path) -> None:
    page = (site / "reference" / "config" / "index.html").read_text()
    # One key whose type, unit, default, shipped value and bounds are all known (config.py).
    row = re.search(r"<tr>\s*<td><code>health\.sustain_s</code></td>(.*?)</tr>", page, re.S)
    assert row, "health.sustain_s has no row"
    cells = [html.unescape(re.sub(r"<[^>]+>", "", c)).strip() for c in re.findall(r"<td>(.*?)</td>", row.group(1), re.S)]
    assert cells[:5] == ["number", "s", "1", "1", ">= 0.01, <= 3600"], cells


def test_cli_reference_names_every_command_and_option(site: Path) -> None:
    from arenaloc.cli import cli

    page = (site / "reference" / "cli" / "index.html").read_text()
    sections = {m.group(1): m.start() for m in re.finditer(r'<h3 id="arenaloc-([a-z-]+)"', page)}
    assert set(cli.commands) <= set(sections), f"commands missing: {set(cli.commands) - set(sections)}"
    starts = sorted(sections.values()) + [len(page)]
    for name, command in cli.commands.items():
        start = sections[name]
        section = html.unescape(page[start:starts[starts.index(start) + 1]])
        for param in command.params:
            if isinstance(param, click.Option) and not param.hidden:
                for opt in param.opts:
                    assert f"<code>{opt}</code>" in section, f"arenaloc {name}: {opt} not in the CLI reference"
