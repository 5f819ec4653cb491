"""The store's writer lock (afmpipe.core.lock) and the rule that nothing POSIX-only is on the import path.

The holders are separate processes started with :mod:`subprocess` and killed with ``Popen.kill``
(SIGKILL on POSIX, TerminateProcess on Windows), so these tests say the same on every OS; only the
fork test is POSIX-only. The tests of ``tests/test_store.py`` (a second writer refused, a killed holder,
re-entrance) run unchanged on top of these.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest

from afmpipe.core.errors import StoreError, StoreLockedError
from afmpipe.core.lock import holder_path, lock_path, read_holder, store_lock

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("afmpipe", "impact")

HOLD = """
import os, sys, time
if len(sys.argv) > 2:
    os.umask(int(sys.argv[2], 8))
from afmpipe.core.lock import store_lock
with store_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def _holder(store: Path, umask: str | None = None) -> subprocess.Popen:
    """A child process that holds the store's lock until it is killed (with this umask, if given)."""
    args = [sys.executable, "-c", HOLD, str(store)] + ([umask] if umask else [])
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _kill(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait()


def _lock_files(store: Path) -> list[str]:
    return sorted(p.name for p in store.parent.iterdir() if p.name.startswith(store.name + ".lock"))


# --------------------------------------------------------------------------- the guarantees
def test_second_writer_refused_at_once_naming_pid_and_since(tmp_path):
    store = tmp_path / "s.nc"
    proc = _holder(store)
    try:
        start = time.monotonic()
        with pytest.raises(StoreLockedError) as info, store_lock(store):
            pass
        waited = time.monotonic() - start
        message = info.value.one_line()
        match = re.search(r"pid (\d+) since (\d{4}-\d\d-\d\d \d\d:\d\d:\d\dZ)", message)
        assert match and int(match.group(1)) == proc.pid, message
        since = datetime.strptime(match.group(2), "%Y-%m-%d %H:%M:%SZ").replace(tzinfo=UTC)
        assert abs((datetime.now(UTC) - since).total_seconds()) < 60
        assert waited < 2.0, f"the refusal waited {waited:.2f} s"
        assert read_holder(store) == match.group(0)
    finally:
        _kill(proc)


@pytest.mark.parametrize("umask", [None, "002", "000"])  # a lab's shared folder: group/world-writable
def test_killed_holder_never_blocks_and_its_files_are_cleared(tmp_path, umask):
    store = tmp_path / "s.nc"
    proc = _holder(store, umask)
    _kill(proc)
    (tmp_path / "s.nc.lock.holder.1234.tmp").write_text("pid 1234", encoding="utf-8")  # killed mid-write
    # the dead holder left its lock and holder files: they are stale, not held
    assert _lock_files(store) == ["s.nc.lock", "s.nc.lock.holder", "s.nc.lock.holder.1234.tmp"]
    assert f"pid {proc.pid}" in holder_path(store).read_text(encoding="utf-8")
    with store_lock(store):
        assert read_holder(store).startswith(f"pid {os.getpid()} since ")
    assert _lock_files(store) == []


def test_normal_release_leaves_no_lock_file(tmp_path):
    store = tmp_path / "s.nc"
    with store_lock(store):
        assert lock_path(store).exists() and holder_path(store).exists()
    assert _lock_files(store) == []
    with pytest.raises(RuntimeError, match="boom"), store_lock(store):
        raise RuntimeError("boom")
    assert _lock_files(store) == []
    # and a later writer in another process takes it
    proc = _holder(store)
    _kill(proc)


def test_reentrant_in_one_process_and_held_until_the_outer_release(tmp_path):
    store = tmp_path / "s.nc"
    refuse = [sys.executable, "-c", textwrap.dedent(f"""
        from afmpipe.core.lock import store_lock
        from afmpipe.core.errors import StoreLockedError
        try:
            with store_lock({str(store)!r}):
                print("took it")
        except StoreLockedError as exc:
            print("refused:", exc.one_line())
    """)]
    with store_lock(store):
        with store_lock(store), store_lock(tmp_path / "." / "s.nc"):  # the same file by another spelling
            pass
        out = subprocess.run(refuse, capture_output=True, text=True, check=True).stdout
        assert out.startswith("refused:") and f"pid {os.getpid()}" in out, out
        assert lock_path(store).exists()
    assert _lock_files(store) == []
    assert subprocess.run(refuse, capture_output=True, text=True, check=True).stdout.startswith("took it")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork is POSIX-only")
def test_a_forked_child_does_not_inherit_the_hold(tmp_path):
    store = tmp_path / "s.nc"
    with store_lock(store):
        pid = os.fork()
        if pid == 0:  # the child: the parent's hold is not its own
            code = 1
            try:
                with store_lock(store):
                    code = 3
            except StoreLockedError:
                code = 0
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0


def test_two_stores_in_one_folder_lock_independently(tmp_path):
    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    proc = _holder(a)
    try:
        with store_lock(b):
            pass
        with pytest.raises(StoreLockedError):
            with store_lock(a):
                pass
    finally:
        _kill(proc)


def test_garbage_in_a_stale_holder_file_is_replaced(tmp_path):
    store = tmp_path / "s.nc"
    holder_path(store).write_bytes(b"\xff\xfe" + b"x" * 10_000)
    with store_lock(store):
        assert read_holder(store).startswith(f"pid {os.getpid()}")
    assert _lock_files(store) == []
    assert read_holder(store) == "another process"  # no file: the refusal's fallback wording


def test_unwritable_place_is_a_store_error(tmp_path):
    blocker = tmp_path / "a file"
    blocker.write_text("not a folder")
    with pytest.raises(StoreError, match="lock file") as info, store_lock(blocker / "s.nc"):
        pass
    assert not isinstance(info.value, StoreLockedError)
    assert blocker.read_text() == "not a folder"


# --------------------------------------------------------------------------- nothing POSIX-only on the path
#: Modules that exist on POSIX only.
POSIX_MODULES = {"fcntl", "termios", "tty", "pty", "pwd", "grp", "resource", "posix", "syslog", "crypt",
                 "spwd", "nis"}
#: ``os`` and ``signal`` names that Windows lacks.
POSIX_OS = {"pread", "pwrite", "preadv", "pwritev", "fork", "forkpty", "getuid", "geteuid", "getgid",
            "getegid", "setsid", "killpg", "getpgid", "fchmod", "fchown", "chown", "lchown", "mkfifo",
            "mknod", "O_DIRECTORY", "O_NOFOLLOW", "O_NONBLOCK", "sync", "statvfs", "fstatvfs",
            "sched_getaffinity", "wait3", "wait4", "WNOHANG", "getloadavg", "uname", "nice", "posix_fadvise"}
POSIX_SIGNAL = {"SIGKILL", "SIGPIPE", "SIGHUP", "SIGALRM", "SIGUSR1", "SIGUSR2", "SIGCHLD", "SIGQUIT",
                "alarm", "setitimer", "pause", "pthread_kill", "siginterrupt"}


def _guarded(tree: ast.AST) -> set[str]:
    """Names a module tests for first (``hasattr(os, "x")`` / ``getattr(os, "x", default)``)."""
    out = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("hasattr", "getattr") and len(node.args) >= 2
                and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str)):
            out.add(node.args[1].value)
    return out


def posix_only_uses(source: str) -> list[str]:
    """Every POSIX-only import or ``os``/``signal`` name a module's source uses unguarded."""
    tree = ast.parse(source)
    guarded = _guarded(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in POSIX_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] in POSIX_MODULES:
                found.append(f"from {node.module} import")
            elif node.module in ("os", "signal"):
                bad = POSIX_OS if node.module == "os" else POSIX_SIGNAL
                found += [f"from {node.module} import {a.name}" for a in node.names if a.name in bad]
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            bad = {"os": POSIX_OS, "signal": POSIX_SIGNAL}.get(node.value.id, set())
            if node.attr in bad and node.attr not in guarded:
                found.append(f"{node.value.id}.{node.attr} (line {node.lineno})")
    return found


def test_the_checker_finds_what_it_looks_for():
    bad = ("import fcntl\nfrom os import pread\nimport os, signal\nos.pread(0, 1, 0)\n"
           "os.kill(1, signal.SIGKILL)\n")
    assert posix_only_uses(bad) == ["import fcntl", "from os import pread", "os.pread (line 4)",
                                    "signal.SIGKILL (line 5)"]
    ok = "import os\nx = os.getloadavg() if hasattr(os, 'getloadavg') else None\nos.replace('a', 'b')\n"
    assert posix_only_uses(ok) == []


def test_no_posix_only_call_in_the_sources():
    found = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            uses = posix_only_uses(path.read_text(encoding="utf-8"))
            if uses:
                found[path.relative_to(REPO).as_posix()] = uses
    assert not found, f"POSIX-only calls (Windows has none of them): {found}"


IMPORT_ALL = """
import importlib, importlib.abc, json, os, pkgutil, sys
repo = sys.argv[1]
offenders = []

class Watch(importlib.abc.MetaPathFinder):
    # who imports a POSIX-only module: the first frame outside importlib is the importer
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in POSIX:
            frame = sys._getframe(1)
            while frame and frame.f_code.co_filename.startswith("<frozen"):
                frame = frame.f_back
            where = frame.f_code.co_filename if frame else "?"
            if where.startswith((os.path.join(repo, "afmpipe"), os.path.join(repo, "impact"))):
                offenders.append([name, where])
        return None

POSIX = set(json.loads(sys.argv[2]))
sys.meta_path.insert(0, Watch())
import afmpipe, impact
cheap = sorted(m for m in POSIX if m in sys.modules)
for pkg in (afmpipe, impact):
    for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        if not info.name.endswith(".__main__"):  # that one runs the CLI
            importlib.import_module(info.name)
print(json.dumps({"cheap": cheap, "offenders": offenders}))
"""


def test_importing_every_module_imports_nothing_posix_only():
    """Each module of both packages imported with a watch on who imports a POSIX-only module: none of
    ours does (libraries may, on their POSIX branch), and ``import afmpipe, impact`` loads none at all."""
    import json

    proc = subprocess.run([sys.executable, "-c", IMPORT_ALL, str(REPO), json.dumps(sorted(POSIX_MODULES))],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["offenders"] == []
    assert set(result["cheap"]) <= {"posix"}, result["cheap"]  # os itself imports posix, on POSIX


def test_the_lock_module_works_without_fcntl(tmp_path):
    """With ``fcntl`` made unimportable (as on Windows) the package imports and the lock still works
    (filelock then falls back to its soft lock: the platform branch is filelock's, not ours)."""
    code = textwrap.dedent(f"""
        import sys, warnings
        sys.modules["fcntl"] = None
        warnings.simplefilter("ignore")
        import afmpipe, impact, afmpipe.core.store as store
        with store.store_lock({str(tmp_path / "s.nc")!r}):
            print("held")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "held", proc.stderr
    assert _lock_files(tmp_path / "s.nc") == []
