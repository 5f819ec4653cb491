"""The console side shared by both commands: exit codes, the CLI runner and progress bars.

Exit codes: 0 success; 1 the run finished but some input was rejected (or, for ``impact``, a
solve hit a bound) and nothing else; 2 a fault of the run stopped it (a manifest fault, a store that
is not afmpipe's, a bug), the store left as it was; 130 interrupted; 141 the reader of stdout went
away (``afmpipe info | head``), ended quietly. Every error is one line on stderr, naming the file and
the key where it has them (``--debug`` adds the traceback); no exception reaches the interpreter,
whose own exit code for one (1) would read as "some input rejected".
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .errors import AfmpipeError

__all__ = ["EXIT_OK", "EXIT_REJECTED", "EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_BROKEN_PIPE", "run_cli",
           "progress_enabled", "progress_iter", "progress_counter"]

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
#: 128 + SIGPIPE, what a shell reports for a program whose output pipe was closed
EXIT_BROKEN_PIPE = 141


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None, prog: str) -> int:
    """Parse ``argv``, run the chosen command, turn every error into one line and an exit code.

    Parameters
    ----------
    parser
        A parser whose subcommands set ``func`` (a callable of the parsed namespace returning an
        exit code).
    argv
        The arguments (default: ``sys.argv[1:]``).
    prog
        The program name that prefixes error lines.

    Returns
    -------
    int
        The exit code: the command's, else :data:`EXIT_ERROR` for an error (an afmpipe error, or
        any other exception: a bug, reported as one line naming where it happened),
        :data:`EXIT_INTERRUPTED`, :data:`EXIT_BROKEN_PIPE`.
    """
    _tolerant_stdout()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_ERROR
    debug = bool(getattr(args, "debug", False))
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at exit in the interpreter's own message
        return code
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except AfmpipeError as exc:
        _error_line(prog, exc.one_line(), debug)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - a bug must not read as "some input rejected" (exit 1)
        _error_line(prog, f"internal error: {unexpected_line(exc)} -- please report it (--debug shows "
                          "the traceback)", debug)
        return EXIT_ERROR


def unexpected_line(exc: BaseException) -> str:
    """An exception afmpipe did not expect as one line: its type, message and the innermost frame of
    the package (file and line) where it was raised.

    >>> try:
    ...     {}["k"]
    ... except KeyError as e:
    ...     unexpected_line(e).startswith("KeyError: 'k'")
    True
    """
    where = ""
    tb = exc.__traceback__
    frames = traceback.extract_tb(tb) if tb is not None else []
    packages = (f"{os.sep}afmpipe{os.sep}", f"{os.sep}impact{os.sep}")
    ours = [f for f in frames if any(p in f.filename for p in packages)]
    if ours or frames:
        f = (ours or frames)[-1]
        where = f" (at {os.path.basename(f.filename)}:{f.lineno} in {f.name})"
    text = f"{type(exc).__name__}: {exc}{where}"
    return " ".join(text.split())


def _error_line(prog: str, text: str, debug: bool) -> None:
    if debug:
        traceback.print_exc()
    try:
        print(f"{prog}: error: {text}", file=sys.stderr)
    except (BrokenPipeError, OSError):
        pass


def _tolerant_stdout() -> None:
    """Print a character stdout's encoding lacks as an escape (``\\u0142``) instead of failing.

    A Windows console or a redirected stdout uses a code page (cp1252...): a file name in Polish or
    Japanese would otherwise make a finished run exit 2 while printing its summary. stderr already
    escapes (Python's default for it).
    """
    reconfigure = getattr(sys.stdout, "reconfigure", None)  # absent on a test's StringIO
    if reconfigure is not None:
        try:
            reconfigure(errors="backslashreplace")
        except (OSError, ValueError):
            pass


def _silence_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so the interpreter's final flush stays quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout is not a file descriptor (tests' StringIO)
        pass


def progress_enabled(progress: bool | None) -> bool:
    """Whether to draw progress bars: as asked, else only when stderr is a terminal."""
    if progress is None:
        return sys.stderr.isatty()
    return bool(progress)


def progress_iter(items: Iterable[Any], progress: bool | None, *, desc: str, unit: str) -> Iterable[Any]:
    """``items``, wrapped in a tqdm bar on stderr when :func:`progress_enabled`."""
    if not progress_enabled(progress):
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit=unit, file=sys.stderr)


def progress_counter(progress: bool | None, total: int, *, unit: str) -> Callable[[int | None], None]:
    """A callback ``step(n)`` that advances a bar by ``n`` (``step(None)`` closes it); a no-op
    when progress is off."""
    if not progress_enabled(progress):
        return lambda n: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit=unit, file=sys.stderr)

    def step(n: int | None) -> None:
        if n is None:
            bar.close()
        else:
            bar.update(n)

    return step
