"""The documentation: its generated pages say what the code does (one source each), its physics page's
numbers are the code's, the tutorial builds with and without the real files, and the site builds
with warnings as errors (slow)."""

from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


@pytest.fixture(scope="module")
def afmdocs():
    spec = importlib.util.spec_from_file_location("afmdocs", DOCS / "_ext" / "afmdocs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _section(text: str, title: str) -> str:
    """The text of the section titled ``title`` (up to the next title of any level)."""
    lines = text.splitlines()
    start = lines.index(title) + 2
    def is_title(i):
        under = lines[i + 1]
        return bool(under) and set(under) <= set("=-~") and len(under) >= len(lines[i]) > 0

    end = next((i for i in range(start, len(lines) - 1) if is_title(i)), len(lines))
    return "\n".join(lines[start:end])


# ---------------------------------------------------------------------------------------- manifest
def test_manifest_page_lists_every_key_of_every_table(afmdocs):
    from afmpipe import manifest

    text = afmdocs.manifest_rst()
    for section, keys in manifest.SECTIONS.items():
        body = _section(text, f"[{section}]")
        for name, key in keys.items():
            assert f"* - ``{name}``" in body, (section, name)
            if key.unit:
                assert f"[{key.unit}]" in body, (section, name)
        assert body.count("**required**") == sum(k.required for k in keys.values()), section
    for table, title in ((manifest.FILE_GROUP_KEYS, "[[curves]] and [[rh_logs]]"),
                         (manifest.CURVE_OPTIONS, "Reader options of [[curves]]"),
                         (manifest.RH_OPTIONS, "Reader options of [[rh_logs]]")):
        body = _section(text, title)
        assert all(f"* - ``{name}``" in body for name in table), title


def test_manifest_page_follows_the_table(afmdocs, monkeypatch):
    """One source: a key added to the schema shows on the page with no other change."""
    from types import MappingProxyType

    from afmpipe import manifest

    extra = manifest.Key("quantity", "m", example='"1 um"', doc="a key that exists only in this test")
    sections = {**manifest.SECTIONS, "probe": {**manifest.SECTIONS["probe"], "tip_radius_xyz": extra}}
    monkeypatch.setattr(manifest, "SECTIONS", MappingProxyType(sections))
    body = _section(afmdocs.manifest_rst(), "[probe]")
    assert "``tip_radius_xyz``" in body and "a key that exists only in this test" in body


def test_manifest_page_example_is_a_valid_manifest(afmdocs, tmp_path):
    import tomllib

    from afmpipe.manifest import parse_manifest

    data = tomllib.loads(afmdocs._manifest_example())
    session = parse_manifest(data, tmp_path)
    assert session.sample.roughness_rms == pytest.approx(2.98e-9)


# ------------------------------------------------------------------------------------------------ CLI
@pytest.mark.parametrize("prog", ["afmpipe", "impact"])
def test_cli_page_lists_every_subcommand_and_option(afmdocs, prog):
    import argparse

    import afmpipe.cli
    import impact.cli

    text = afmdocs.cli_rst()
    build = {"afmpipe": afmpipe.cli.build_parser, "impact": lambda: impact.cli.build_parser(lazy=False)}[prog]
    top = build()
    subs = afmdocs._subparsers(top)
    assert subs
    for name, sub in subs.items():
        if hasattr(sub, "populate"):
            sub.populate()
        body = _section(text, f"``{prog} {name}``")
        options = [o for a in sub._actions if a.help != argparse.SUPPRESS for o in a.option_strings
                   if o not in ("-h", "--help")]
        assert options, name
        for option in options:
            assert f"``{option}" in body, (prog, name, option)


# ---------------------------------------------------------------------------------------------- store
def test_store_page_lists_every_variable_with_its_units(afmdocs):
    from afmpipe.core import cf

    text = afmdocs.store_rst()
    for kind, table in cf.VARIABLES.items():
        path = afmdocs.group_paths()[kind]
        body = _section(text, f"``{path}``")
        for name, var in table.items():
            row = body.split(f"* - ``{name}``", 1)
            assert len(row) == 2, (kind, name)
            if var.units:
                assert row[1].splitlines()[1].strip() == f"- ``{var.units}``", (kind, name)
            if var.standard_name:
                assert f"``{var.standard_name}``" in row[1].split("* -")[0], (kind, name)


# -------------------------------------------------------------------------------------------- physics
def test_humidity_page_numbers_are_the_codes():
    from afmpipe.core import materials
    from afmpipe.humidity import kelvin_critical_rh, saturation_force

    page = (DOCS / "physics" / "humidity.rst").read_text()
    paper, iapws = materials.liquid("water"), materials.water_at("20 degC")
    for w in (paper, iapws):
        assert f"{w.surface_tension * 1e3:.2f} mN/m" in page
        rh = kelvin_critical_rh("2.98 nm", w.surface_tension, w.molar_volume, w.temperature)
        assert f"**{rh:.1f} %**" in page
        # the page's formula, evaluated independently of the code
        gamma_vm = w.surface_tension * w.molar_volume
        assert rh == pytest.approx(100 * math.exp(-2 * gamma_vm / (8.314462618 * w.temperature * 2.98e-9)))
    no2 = kelvin_critical_rh("5.96 nm", paper.surface_tension, paper.molar_volume, paper.temperature)
    assert f"**{no2:.1f} %**" in page and f"{paper.molar_volume * 1e6:.2f} cm³/mol" in page
    assert f"**{saturation_force('15.52 um', '73 mN/m') * 1e6:.2f} µN**" in page


# ------------------------------------------------------------------------------------------- tutorial
def test_tutorial_without_the_real_files_uses_a_generated_session(afmdocs, monkeypatch, tmp_path):
    monkeypatch.setattr(afmdocs, "REAL_DATA", tmp_path / "absent")
    text = afmdocs.tutorial_rst()
    assert "a generated session" in text
    assert "``afmpipe ingest my-session --store store.nc`` (exit code 0)" in text
    assert "``afmpipe extract --store store.nc`` (exit code 0)" in text
    assert re.search(r"extracted F_crit of \d+ of 24 curves", text)


def test_tutorial_on_the_real_files(afmdocs, real_data):
    text = afmdocs.tutorial_rst()
    assert "real files of other labs" in text
    for rel, _ in afmdocs.TUTORIAL_FILES:
        if (real_data / rel).is_file():
            assert f"``{Path(rel).name}``" in text
    assert "``curves/fmt-jpk-fd_spot3-0192.jpk-force:0``" in text  # its pull-off force, in the table


# ------------------------------------------------------------------------------------------ the build
@pytest.mark.slow
def test_the_site_builds_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    pytest.importorskip("pydata_sphinx_theme")
    pytest.importorskip("myst_parser")
    out = tmp_path / "html"
    p = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", "-q",
                        str(DOCS), str(out)], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    for page in ("index", "install", "tutorial", "manifest", "store", "cli", "api", "physics/humidity",
                 "impact_model", "impact_speed", "references"):
        assert (out / f"{page}.html").is_file(), page
    assert "fit_rh_law" in (out / "api" / "afmpipe.humidity.fit_rh_law.html").read_text()
