"""The package as a lab installs it: the wheel and sdist ``python -m build`` makes, their contents, the
metadata (license, version, extras), and the wheel installed into a fresh venv outside the checkout.

The fast fresh-venv test installs the wheel with ``--no-deps`` into a venv that sees the project venv's
site-packages through a ``.pth`` file (the dependencies are not downloaded again), runs everything from a
temporary folder and checks that ``afmpipe`` and ``impact`` are imported from the fresh venv, so a module
or a data file missing from the wheel fails there. The ``slow`` variant installs the wheel with all its
dependencies from the registry. ``make wheel-test`` runs both and prints the wheel's contents.
"""

from __future__ import annotations

import email.parser
import json
import os
import re
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest

from afmpipe.core import __version__

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("afmpipe", "impact")
#: The optional-dependency groups, named for what they add.
EXTRAS = {"dask", "notebook", "export", "browser", "docs", "zarr", "test"}
#: The session the fresh venv runs: enough curves on the demo's set points for a short run.
SYNTH_ARGS = ("--n-curves", "60", "--n-samples", "150", "--seed", "5", "--quiet")


def _env() -> dict[str, str]:
    """The environment of the child processes: no virtualenv or PYTHONPATH of ours leaks into them."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    # byte-compiling is wanted in an install; with it disabled setuptools prints 'warning: ... disabled'
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONUTF8"] = "1"
    return env


def _run(cmd: list[str | os.PathLike[str]], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    shown = " ".join(map(str, cmd))
    assert proc.returncode == 0, f"{shown} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> dict[str, Path | str]:
    """``python -m build`` of the checkout (sdist, then the wheel built from the sdist) and its log."""
    out = tmp_path_factory.mktemp("dist")
    proc = _run([sys.executable, "-m", "build", "--outdir", out, REPO], cwd=out)
    wheels, sdists = list(out.glob("*.whl")), list(out.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in out.iterdir())
    return {"wheel": wheels[0], "sdist": sdists[0], "log": proc.stdout + proc.stderr}


def _wheel_names(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as zf:
        return zf.namelist()


def _metadata(wheel: Path):
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        return email.parser.Parser().parsestr(zf.read(name).decode("utf-8"))


# --------------------------------------------------------------------------- the build and its contents
def test_build_makes_wheel_and_sdist_without_warnings(dist):
    assert dist["wheel"].name == f"afmpipe-{__version__}-py3-none-any.whl"
    assert dist["sdist"].name == f"afmpipe-{__version__}.tar.gz"
    # file names are not warnings (afmpipe/run_warnings.py is copied and added)
    warned = [line for line in dist["log"].splitlines()
              if re.search(r"(?i)warn|deprecat", re.sub(r"\S+\.py\b", "", line))]
    assert not warned, "the build warned:\n" + "\n".join(warned)


def test_wheel_holds_every_module_the_data_files_and_the_license(dist):
    names = _wheel_names(dist["wheel"])
    print(f"\n{dist['wheel'].name}: {len(names)} files")
    print("\n".join(f"  {n}" for n in names))
    sources = {p.relative_to(REPO).as_posix() for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    assert sources, "no sources found"
    assert sources - set(names) == set(), "modules missing from the wheel"
    data = {p.relative_to(REPO).as_posix() for pkg in PACKAGES for p in (REPO / pkg).rglob("*")
            if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts}
    assert "afmpipe/reporting/gallery.js" in data and data <= set(names), "package data not in the wheel"
    info = f"afmpipe-{__version__}.dist-info"
    assert f"{info}/licenses/LICENSE" in names
    with zipfile.ZipFile(dist["wheel"]) as zf:
        assert zf.read(f"{info}/licenses/LICENSE") == (REPO / "LICENSE").read_bytes()
        scripts = zf.read(f"{info}/entry_points.txt").decode()
    assert "afmpipe = afmpipe.cli:main" in scripts and "impact = impact.cli:main" in scripts
    tops = {n.split("/")[0] for n in names if not n.startswith(info)}
    assert tops == set(PACKAGES), f"the wheel installs more than the two packages: {sorted(tops)}"


def test_sdist_holds_license_changelog_readme(dist):
    with tarfile.open(dist["sdist"]) as tf:
        names = {n.split("/", 1)[1] for n in tf.getnames() if "/" in n}
    assert {"LICENSE", "CHANGELOG.md", "README.md", "pyproject.toml", "afmpipe/reporting/gallery.js"} <= names


def test_metadata_license_version_extras(dist):
    meta = _metadata(dist["wheel"])
    assert meta["Name"] == "afmpipe" and meta["Version"] == __version__
    assert meta["License-Expression"] == "MIT" and meta["License-File"] == "LICENSE"
    assert set(meta.get_all("Provides-Extra")) == EXTRAS
    assert "LICENSE" in (REPO / "LICENSE").read_text() or "MIT License" in (REPO / "LICENSE").read_text()
    requires = meta.get_all("Requires-Dist")
    assert any(r.startswith("filelock") and "extra" not in r for r in requires), "filelock must be required"


def test_pyproject_is_valid_and_names_the_version_once():
    proc = subprocess.run([sys.executable, "-m", "validate_pyproject", str(REPO / "pyproject.toml")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "version" not in project["project"] and project["project"]["dynamic"] == ["version"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "afmpipe.core.__version__"}
    assert set(project["project"]["optional-dependencies"]) == EXTRAS
    docs = {re.split(r"[<>=\[ ]", r)[0] for r in project["project"]["optional-dependencies"]["docs"]}
    assert docs >= {"sphinx", "numpydoc", "pydata-sphinx-theme"}
    # the literal is typed in one place in the sources
    typed = [p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py") if f'"{__version__}"' in p.read_text()]
    assert [p.relative_to(REPO).as_posix() for p in typed] == ["afmpipe/core/__init__.py"]


def test_version_is_pep440_and_the_changelog_follows_it():
    from packaging.version import Version

    version = Version(__version__)
    text = (REPO / "CHANGELOG.md").read_text(encoding="utf-8")
    assert text.startswith("# Changelog\n") and "keepachangelog.com" in text
    headings = re.findall(r"^## \[([^\]]+)\](?: - (\d{4}-\d{2}-\d{2}))?$", text, flags=re.M)
    assert headings and headings[0] == ("Unreleased", ""), "the first section is [Unreleased]"
    releases = [(Version(v), d) for v, d in headings[1:]]
    assert releases and all(d for _, d in releases), "every release has a date"
    assert releases == sorted(releases, reverse=True), "newest release first, dates not going back"
    newest = releases[0][0]
    assert version.release > newest.release if version.is_devrelease else version == newest
    sections = set(re.findall(r"^### (.+)$", text, flags=re.M))
    assert sections and sections <= {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}


@pytest.mark.parametrize("prog", PACKAGES)
def test_both_commands_print_the_version(prog):
    proc = subprocess.run([sys.executable, "-c", f"import sys; from {prog}.cli import main; sys.exit(main())",
                           "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"{prog} {__version__}"


# --------------------------------------------------------------------------- the wheel in a fresh venv
def _site_packages(python: Path) -> Path:
    out = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                         capture_output=True, text=True, check=True).stdout.strip()
    return Path(out)


def _fresh_venv(root: Path, *, with_pip: bool) -> Path:
    """A new venv under ``root`` (outside the checkout); its python."""
    venv = root / "venv"
    args = [sys.executable, "-m", "venv", venv] + ([] if with_pip else ["--without-pip"])
    _run(args, cwd=root)
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    assert python.exists()
    return python


def _script(python: Path, name: str) -> Path:
    return python.parent / (f"{name}.exe" if os.name == "nt" else name)


def _use_installed(python: Path, work: Path) -> dict[str, str]:
    """Run the installed package from ``work``: versions, an impact, a generated session, a short run."""
    where = json.loads(_run([python, "-c", "import json, afmpipe, impact, afmpipe.core.lock as l; "
                             "print(json.dumps([afmpipe.__file__, impact.__file__, l.__file__]))"],
                            cwd=work).stdout)
    venv = python.parent.parent.resolve()
    for path in where:
        assert Path(path).resolve().is_relative_to(venv), f"{path} is not in the fresh venv {venv}"
        assert not Path(path).resolve().is_relative_to(REPO), f"{path} comes from the checkout"
    out = {}
    for prog in PACKAGES:
        out[f"{prog} --version"] = _run([_script(python, prog), "--version"], cwd=work).stdout.strip()
        assert out[f"{prog} --version"] == f"{prog} {__version__}"
    sim = _run([_script(python, "impact"), "simulate", "--v0", "1 m/s", "--delta", "500 um", "--json"],
               cwd=work)
    result = json.loads(sim.stdout)
    assert result["outcome"] in ("rebound", "captured") and result["v1"] < 0 < result["e0"]
    out["impact simulate"] = f"outcome {result['outcome']}, e_wet {result['e_wet']:.4f}"
    synth = _run([_script(python, "afmpipe"), "synth", "session", *SYNTH_ARGS], cwd=work)
    run = _run([_script(python, "afmpipe"), "run", "session", "--store", "store.nc", "--report", "report"],
               cwd=work)
    report = (work / "report" / "report.html").read_text(encoding="utf-8")
    gallery_js = (REPO / "afmpipe" / "reporting" / "gallery.js").read_text(encoding="utf-8")
    assert gallery_js.strip()[:200] in report, "the report lacks the gallery script (package data)"
    info = _run([_script(python, "afmpipe"), "info", "store.nc"], cwd=work)
    assert f"afmpipe {__version__}" in info.stdout, info.stdout
    out["afmpipe synth"] = synth.stdout.strip()
    out["afmpipe run"] = run.stdout.strip()
    assert not list(work.glob("*.lock*")), "a lock file was left behind"
    return out


def _print_outputs(title: str, outputs: dict[str, str]) -> None:
    print(f"\n--- {title}")
    for cmd, text in outputs.items():
        print(f"$ {cmd}\n{text}")


def test_wheel_in_a_fresh_venv_outside_the_checkout(dist, tmp_path):
    """Fast: the wheel without its dependencies, which come from the project venv through a .pth."""
    python = _fresh_venv(tmp_path, with_pip=False)
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", dist["wheel"]],
         cwd=tmp_path)
    project_site = _site_packages(Path(sys.executable))
    (_site_packages(python) / "_project_deps.pth").write_text(f"{project_site}\n", encoding="utf-8")
    work = tmp_path / "work"
    work.mkdir()
    _print_outputs("fresh venv (wheel --no-deps, dependencies via .pth)", _use_installed(python, work))


@pytest.mark.slow
def test_wheel_with_its_dependencies_from_the_registry(dist, tmp_path):
    """Slow: ``pip install afmpipe-*.whl`` into a bare venv, every dependency from the registry."""
    python = _fresh_venv(tmp_path, with_pip=True)
    _run([python, "-m", "pip", "install", "--quiet", dist["wheel"]], cwd=tmp_path, timeout=1800)
    work = tmp_path / "work"
    work.mkdir()
    _print_outputs("fresh venv (wheel with its dependencies)", _use_installed(python, work))
