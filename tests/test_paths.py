"""Paths as labs name them: spaces and non-ASCII characters in the session folder, the curve and RH-log
file names, the manifest's glob, the store and the report folder, through every step.

The command lines run with stdout in a Windows code page (``PYTHONIOENCODING=cp1252``), which has
``ü`` but neither ``ł`` nor ``測``: a name it cannot print is escaped, never a failed run. A source scan
checks that every text file the packages open names its encoding (Windows' default is the code page,
not UTF-8).
"""

from __future__ import annotations

import ast
import html
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from afmpipe.core.errors import StoreLockedError

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("afmpipe", "impact")
#: The session folder and the store, relative to a temporary root (the commands run from there).
SESSION = Path("Messung März 2026") / "Probe ü 1"
STORE = Path("Ergebnisse ö") / "Studie ß ł 測 1.nc"
CURVES_DIR = "Kurven ä"
RH_LOG = "Feuchte März ß.log"
#: Special names for the first curve files (German, Polish, Japanese); the others are German.
SPECIAL = {1: "Kurve ü (März) 0001.txt", 2: "Próbka ł 0002.txt", 3: "測定 0003.txt"}
N_CURVES = 60


def _curve_name(i: int) -> str:
    return SPECIAL.get(i, f"Kurve ü (März) {i:04d}.txt")


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """A generated session under a non-ASCII folder, its curves and RH log renamed, its glob edited."""
    from afmpipe.synth import generate_session

    root = tmp_path_factory.mktemp("paths ä")
    session = root / SESSION
    generate_session(session, n_curves=N_CURVES, n_samples=150, seed=5)
    (session / "curves").rename(session / CURVES_DIR)
    for path in sorted((session / CURVES_DIR).glob("curve_*.txt")):
        path.rename(path.with_name(_curve_name(int(re.search(r"\d+", path.name).group()))))
    (session / "rh" / "vaisala.log").rename(session / "rh" / RH_LOG)
    manifest = session / "session.toml"
    text = manifest.read_text(encoding="utf-8")
    assert 'glob = "curves/*.txt"' in text
    text = text.replace('glob = "curves/*.txt"', f'glob = "{CURVES_DIR}/*.txt"')
    manifest.write_text(text, encoding="utf-8")
    return root


MAIN = "import sys; from afmpipe.cli import main; sys.exit(main())"


def _cli(root: Path, *args: str | os.PathLike[str]) -> subprocess.CompletedProcess:
    """``afmpipe ARGS`` from ``root``, stdout in cp1252 as on a Windows console."""
    env = {**os.environ, "PYTHONIOENCODING": "cp1252"}
    proc = subprocess.run([sys.executable, "-c", MAIN, *map(str, args)], cwd=root, env=env,
                          capture_output=True, timeout=600)
    out, err = proc.stdout.decode("cp1252"), proc.stderr.decode("utf-8", "replace")
    assert proc.returncode == 0, f"afmpipe {args} exited {proc.returncode}:\n{out}\n{err}"
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _stored_files(store: Path, group: str = "/quasi_static/curves") -> set[str]:
    from afmpipe.core.store import read_group

    return set(read_group(store, group)["file"].values.tolist())


def _expected_files() -> set[str]:
    return {f"{CURVES_DIR}/{_curve_name(i)}" for i in range(1, N_CURVES + 1)}


def _no_lock_files(folder: Path) -> None:
    assert not [p.name for p in folder.iterdir() if ".lock" in p.name]


@pytest.fixture(scope="module")
def cli_store(root) -> dict[str, str]:
    """Each quasi-static step through the command line on the non-ASCII session and store."""
    out = {"ingest": _cli(root, "ingest", SESSION, "--store", STORE).stdout}
    out["files after ingest"] = _stored_files(root / STORE, "/quasi_static/force_curves")
    out["ingest again"] = _cli(root, "ingest", SESSION, "--store", STORE).stdout
    for step in ("extract", "fit"):
        out[step] = _cli(root, step, "--store", STORE).stdout
    out["report"] = _cli(root, "report", "--store", STORE, "--out", "Bericht é").stdout
    return out


def test_each_step_through_the_cli(root, cli_store):
    # cp1252 has ö and ß but neither ł nor 測: those are escaped, and the run does not fail
    shown = str(STORE).replace("ł", "\\u0142").replace("測", "\\u6e2c")
    assert "0 files rejected" in cli_store["ingest"] and f"-> {shown}" in cli_store["ingest"], cli_store
    assert cli_store["files after ingest"] == _expected_files()
    # the second ingest finds every file in the store by its (non-ASCII) name and its sha256
    assert f"({N_CURVES} reused from the store)" in cli_store["ingest again"]
    assert _stored_files(root / STORE) == _expected_files()
    page = (root / "Bericht é" / "report.html").read_text(encoding="utf-8")
    for name in SPECIAL.values():
        label = f"{CURVES_DIR}/{name}"
        assert any(form in page for form in (label, html.escape(label), json.dumps(label)[1:-1])), name
    assert "report.html" in cli_store["report"]
    _no_lock_files((root / STORE).parent)


def test_export_and_show_with_non_ascii_names(root, cli_store):
    _cli(root, "export", STORE, "--csv", "Tabellen ü", "--xlsx", "Tabelle ü.xlsx")
    curves_csv = (root / "Tabellen ü" / "curves.csv").read_text(encoding="utf-8")
    for name in SPECIAL.values():
        assert f"{CURVES_DIR}/{name}," in curves_csv, name
    assert (root / "Tabelle ü.xlsx").read_bytes()[:2] == b"PK"
    png = root / "Bild 測 ü.png"
    _cli(root, "show", STORE, f"{CURVES_DIR}/{SPECIAL[3]}:0", "--out", png.name)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _no_lock_files((root / STORE).parent)


def test_run_with_absolute_paths(root):
    store = root / "Lauf ü" / "Studie ß.nc"
    report = root / "Lauf ü" / "Bericht é"
    out = _cli(root.parent, "run", root / SESSION, "--store", store, "--report", report).stdout
    assert "critical RH (fit)" in out
    assert _stored_files(store) == _expected_files()
    assert (report / "report.html").exists() and (report / "summary.json").exists()
    _no_lock_files(store.parent)


def test_lock_on_a_non_ascii_store_names_its_holder(root):
    from afmpipe.core.lock import store_lock

    store = root / "Sperre ü 測" / "Studie ß.nc"
    code = ("import sys, time\nfrom afmpipe.core.lock import store_lock\n"
            "with store_lock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(store)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(StoreLockedError, match=f"pid {proc.pid} since"), store_lock(store):
            pass
    finally:
        proc.kill()
        proc.wait()
    with store_lock(store):
        pass
    _no_lock_files(store.parent)


# --------------------------------------------------------------------------- text files name their encoding
def text_io_without_encoding(source: str) -> list[str]:
    """Text-mode ``open``/``Path.open``/``read_text``/``write_text`` calls that leave the encoding to
    the platform (UTF-8 on Linux and macOS, the code page on Windows)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call) or any(k.arg == "encoding" for k in node.keywords):
            continue
        func, args = node.func, node.args
        mode = next((k.value for k in node.keywords if k.arg == "mode"), None)
        if isinstance(func, ast.Attribute) and func.attr in ("read_text", "write_text"):
            if len(args) < (2 if func.attr == "write_text" else 1):
                found.append(f"{func.attr} (line {node.lineno})")
        elif isinstance(func, ast.Name) and func.id == "open":
            mode = args[1] if len(args) > 1 else mode
        elif isinstance(func, ast.Attribute) and func.attr == "open" and args and _is_mode(args[0]):
            mode = args[0]  # Path.open(mode): a zip or tar member's open takes a name first
        else:
            continue
        if isinstance(func, ast.Attribute) and func.attr != "open":
            continue
        if mode is None or (isinstance(mode, ast.Constant) and "b" not in str(mode.value)):
            found.append(f"open (line {node.lineno})")
    return found


def _is_mode(node: ast.expr) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, str) and bool(
        re.fullmatch(r"[rwaxt+]+", node.value))


def test_the_encoding_checker_finds_what_it_looks_for():
    bad = ("open(p)\nopen(p, 'w')\np.read_text()\np.write_text(s)\np.open('r')\n")
    assert text_io_without_encoding(bad) == ["open (line 1)", "open (line 2)", "read_text (line 3)",
                                             "write_text (line 4)", "open (line 5)"]
    ok = ("open(p, 'rb')\nopen(p, encoding='utf-8')\np.read_text(encoding='utf-8')\np.read_bytes()\n"
          "zf.open(name)\np.write_text(s, 'utf-8')\nos.open(p, 0)\n")
    assert text_io_without_encoding(ok) == []


def test_every_text_file_names_its_encoding():
    found = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            calls = text_io_without_encoding(path.read_text(encoding="utf-8"))
            if calls:
                found[path.relative_to(REPO).as_posix()] = calls
    assert not found, f"text I/O with the platform's encoding (cp1252 on Windows): {found}"
