"""The benchmarks' shared command line: flags for argparse, Hydra overrides for the config.

A benchmark that composes ``conf/`` takes Hydra overrides anywhere on its command line, before or
after its flags, so a list flag such as ``--tasks`` never swallows them::

    python -m benchmarks.keypoints --tasks rope demo.seed=11
    python -m benchmarks.keypoints demo.seed=11 --tasks rope wiping --device cuda

A token is an override when it contains ``=`` and does not start with ``-`` (``key=value``,
``+key=value``), or starts with ``~`` (a deletion); every other token is a flag or a flag's value.
A flag value that contains ``=`` is written ``--flag=value``. A bare ``--`` is ignored. Task and
optimizer names are checked against ``conf/task/`` and ``conf/optimizer/``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from benchmarks.compose import options

OVERRIDES_HELP = """\
Hydra overrides of conf/ (key=value, +key=value, ~key) may come anywhere on the command line,
before or after the flags; they apply to every config the benchmark composes."""


def is_override(token: str) -> bool:
    """Whether a command-line token is a Hydra override rather than a flag or a flag's value."""
    return token.startswith("~") or ("=" in token and not token.startswith("-"))


def split_overrides(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(flags, overrides) of ``argv``, each in the order given; a bare ``--`` is dropped."""
    flags, overrides = [], []
    for token in argv:
        if token == "--":
            continue
        (overrides if is_override(token) else flags).append(token)
    return flags, overrides


def option_of(group: str) -> Callable[[str], str]:
    """An argparse ``type`` that accepts only the options of ``conf/<group>/``, naming them when it refuses."""

    def check(name: str) -> str:
        valid = options(group)
        if name not in valid:
            raise argparse.ArgumentTypeError(f"{name!r} is not an option of conf/{group}/ (valid: {', '.join(valid)})")
        return name

    check.__name__ = group  # argparse names the type in some messages
    return check


class BenchmarkParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` that takes Hydra overrides anywhere and returns them as ``overrides``.

    Args:
        doc: the benchmark's module docstring, shown by ``--help``.
        overrides: whether the benchmark takes Hydra overrides; False for one that composes no
            config or whose own flag values contain ``=``: then every token goes to argparse.

    The ``add_*`` methods declare the flags that several benchmarks share, with the same names and
    meaning everywhere. Run as ``python -m benchmarks.<name>``, usage lines name that command.
    """

    def __init__(self, doc: str, overrides: bool = True) -> None:
        script = Path(sys.argv[0])
        prog = f"python -m benchmarks.{script.stem}" if script.parent == Path(__file__).parent else None
        super().__init__(
            prog=prog,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            epilog=OVERRIDES_HELP if overrides else None,
        )
        self.takes_overrides = overrides

    def parse_args(self, args: Sequence[str] | None = None, namespace=None) -> argparse.Namespace:
        """Parse the flags of ``args`` (default ``sys.argv[1:]``); ``.overrides`` holds its Hydra overrides."""
        if not self.takes_overrides:
            return super().parse_args(args, namespace)
        flags, overrides = split_overrides(sys.argv[1:] if args is None else args)
        parsed = super().parse_args(flags, namespace)
        parsed.overrides = overrides
        return parsed

    def add_tasks(self, default: list[str] | None = None) -> None:
        """``--tasks``: options of ``conf/task/`` (default: every task)."""
        default = default or options("task")
        self.add_argument(
            "--tasks",
            nargs="+",
            type=option_of("task"),
            default=default,
            metavar="TASK",
            help=f"tasks of conf/task/ (default: {' '.join(default)})",
        )

    def add_seeds(self, default: list[int], what: str = "optimizer seeds (seed=S)") -> None:
        """``--seeds``: integers."""
        self.add_argument(
            "--seeds",
            nargs="+",
            type=int,
            default=default,
            metavar="S",
            help=f"{what} (default: {' '.join(map(str, default))})",
        )

    def add_trials(self, default: int) -> None:
        """``--trials``: trials per run."""
        self.add_argument("--trials", type=int, default=default, help="trials per run (default: %(default)s)")

    def add_device(self, nargs: str | None = None) -> None:
        """``--device``: where the keypoint model trains and runs (``perception.device``), default cpu."""
        self.add_argument(
            "--device",
            nargs=nargs,
            default=["cpu"] if nargs else "cpu",
            help="perception.device: cpu, cuda, cuda:N or auto (default: cpu)",
        )

    def add_out(self, default: Path | None, what: str) -> None:
        """``--out``: where the benchmark writes."""
        self.add_argument("--out", type=Path, default=default, help=f"{what} (default: %(default)s)")
