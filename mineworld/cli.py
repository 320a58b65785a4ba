"""The command-line conventions of every script in the project: range-checked argparse types, and
one top-level handler that turns a known failure into one line.

    parser.add_argument("--num-envs", type=cli.positive_int, default=16, help="...")
    cli.add_debug_flag(parser)
    ...
    if __name__ == "__main__":
        cli.run(train, parse_args())

A flag out of its range stops at parsing (argparse's usage line, then
``<script>: error: argument --flag: 'value' is not ...``), before anything is read or written. A
known failure while running prints ``<script>: error: <file or value>: <problem>`` and exits with
status 1; ``--debug`` or ``SEIHAI_DEBUG=1`` re-raises it with its traceback. Known failures are the
errors that describe bad input: ``ValueError`` (and so ``mineworld.data.DatasetError``, the artifact
loaders' mismatch errors, JSON decode errors), ``OSError`` (missing files, a full disk, a path
through a file), gymnasium's errors and a missing optional package. Anything else is a bug and keeps
its traceback. Ctrl-C prints one line saying that the finished files are kept and exits with 130,
the shell's status for an interrupt.

Long work (datasets, training loops, evaluations, sweeps) shows a progress bar with its rate and
time left (``progress``, through tqdm) when stderr is a terminal; in a log file or under pytest
there is no bar, and the scripts' own periodic lines are the record.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path, PurePath
from typing import Any

import gymnasium

DEBUG_ENV = "SEIHAI_DEBUG"
KNOWN_FAILURES = (ValueError, OSError, gymnasium.error.Error, ModuleNotFoundError)
MAX_SEED = 2**32 - 1  # np.random.seed's limit


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every script's ``--help``: its docstring as written, and after each flag's help its default,
    where the flag has one and the help does not already say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            not action.option_strings
            or "default" in text
            or any(action.default is none for none in (None, False, argparse.SUPPRESS))
        ):
            return text
        return f"{text} (default: %(default)s)"


# ----------------------------------------------------------------------------------- argparse types
def _parsed(
    text: str, convert: Callable[[str], Any], valid: Callable[[Any], bool], what: str
) -> Any:
    try:
        value = convert(text)
    except ValueError:
        value = None
    if value is None or not valid(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (counts, sizes, step budgets)."""
    return _parsed(text, int, lambda v: v >= 1, "an integer >= 1")


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (counts where 0 means none, e.g. ``--eval-episodes 0``: skip)."""
    return _parsed(text, int, lambda v: v >= 0, "an integer >= 0")


def pair_batch(text: str) -> int:
    """A minibatch size >= 2, drawn half from each of two sources (SQIL's demo and agent data)."""
    return _parsed(text, int, lambda v: v >= 2, "an integer >= 2 (half demo, half agent)")


def seed(text: str) -> int:
    """A seed: an integer in [0, 2**32 - 1], what numpy, torch and the envs all take."""
    return _parsed(
        text, int, lambda v: 0 <= v <= MAX_SEED, f"a seed (an integer in [0, {MAX_SEED}])"
    )


def positive_float(text: str) -> float:
    """A finite number > 0 (learning rates, temperatures, margins)."""
    return _parsed(text, float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (weights and temperatures where 0 has a meaning)."""
    return _parsed(text, float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")


def fraction(text: str) -> float:
    """A number in [0, 1] (shares, probabilities, discounts)."""
    return _parsed(text, float, lambda v: 0 <= v <= 1, "a number in [0, 1]")


def run_name(text: str) -> str:
    """A relative path inside ``runs/``: not empty, not absolute, no ``..``."""
    parts = PurePath(text).parts
    return _parsed(
        text,
        str,
        lambda v: bool(parts) and not PurePath(v).is_absolute() and ".." not in parts,
        "a relative path inside runs/ (no '..')",
    )


def _writable_place(path: Path) -> str | None:
    """Why ``path`` cannot be created (a file in the way, an unwritable directory), or None if it
    can."""
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                return f"{parent} is a file, not a directory"
            return None if os.access(parent, os.W_OK) else f"{parent} is not writable"
    return None


def output_file(text: str) -> str:
    """A file to write (a checkpoint, codebooks, JSON): not a directory, and its directory can be
    made."""
    path = Path(text)
    why = f"{path} is a directory" if path.is_dir() else _writable_place(path)
    if why:
        raise argparse.ArgumentTypeError(f"{text!r}: cannot write there: {why}")
    return text


def output_dir(text: str) -> str:
    """A directory to write into (made if missing): not a file, and it can be made."""
    path = Path(text)
    if path.is_dir():
        return text
    why = f"{path} is a file, not a directory" if path.exists() else _writable_place(path)
    if why:
        raise argparse.ArgumentTypeError(f"{text!r}: cannot write there: {why}")
    return text


def input_file(text: str) -> str:
    """A file to read: it exists and is not a directory."""
    path = Path(text)
    if not path.is_file():
        why = "is a directory" if path.is_dir() else "does not exist"
        raise argparse.ArgumentTypeError(f"{text!r}: cannot read it: {path} {why}")
    return text


def env_id(text: str) -> str:
    """A registered gymnasium id (``import mineworld`` registers mineworld's) or a real
    ``MineRL...`` id, which needs minerl only when the env is built."""
    if text.startswith("MineRL") or text in gymnasium.registry:
        return text
    known = sorted(i for i in gymnasium.registry if i.startswith("mineworld/"))
    raise argparse.ArgumentTypeError(
        f"{text!r} is not a registered env id (mineworld's: {', '.join(known)}; "
        f"or a MineRL...-v0 id with minerl installed)"
    )


def add_debug_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show the traceback of a failure instead of one line (or set {DEBUG_ENV}=1)",
    )


# ----------------------------------------------------------------------------------- the handler
def describe(error: BaseException) -> str:
    """One line: ``<file>: <problem>`` for an OSError that names its file, else the error's own
    message (the project's errors start with the file, flag or value they are about)."""
    if isinstance(error, OSError) and error.filename is not None:
        text = f"{error.filename}: {error.strerror or error}"
    else:
        text = str(error) or type(error).__name__
    return " ".join(text.split())


class _NoBar:
    """What ``progress`` gives where no bar is drawn: the same calls, doing nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def progress(total: int, desc: str, unit: str = "step") -> Any:
    """A progress bar on stderr over ``total`` ``unit``s, with rate and time left (tqdm), where
    stderr is a terminal and tqdm is installed (requirements.txt); elsewhere one that draws
    nothing. ``update(n)``, ``close()``, or use it as a context manager."""
    if not sys.stderr.isatty():
        return _NoBar()
    try:
        from tqdm import tqdm
    except ModuleNotFoundError:
        return _NoBar()
    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True)


def progress_range(n: int, desc: str, unit: str = "epoch") -> Iterator[int]:
    """``range(n)`` with a ``progress`` bar."""
    with progress(n, desc, unit) as bar:
        for i in range(n):
            yield i
            bar.update()


def debugging(args: argparse.Namespace | None = None) -> bool:
    return bool(getattr(args, "debug", False)) or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def run(
    main: Callable[[argparse.Namespace], Any], args: argparse.Namespace, prog: str | None = None
) -> Any:
    """``main(args)``; a known failure becomes ``<prog>: error: <describe(error)>`` on stderr and
    exit status 1, unless ``args.debug`` or $SEIHAI_DEBUG asks for the traceback."""
    try:
        return main(args)
    except KeyboardInterrupt:
        if debugging(args):
            raise
        # every dataset, checkpoint and results file is written to a temporary name and renamed
        # when whole, so an interrupt leaves the finished files and no half-written one
        print(
            f"\n{prog or os.path.basename(sys.argv[0])}: interrupted; every file it finished is "
            "kept, and none is left half-written (rerun the same command to go on)",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    except KNOWN_FAILURES as error:
        if debugging(args):
            raise
        print(f"{prog or os.path.basename(sys.argv[0])}: error: {describe(error)}", file=sys.stderr)
        raise SystemExit(1) from None
