"""The ``czo`` command: one module per sub-command, each with ``register(sub)`` and ``run``.

* ``czo sync MESH_DIR --out RESULT`` (:mod:`czo.cli.sync`) -- load every mesh of a folder,
  build the initial map network (map files, landmarks or automatic), refine it, write a
  result file (:mod:`czo.io.results`) and print a one-screen summary;
* ``czo export RESULT A B`` (:mod:`czo.cli.export`) -- the dense map ``A -> B`` as a text or
  ``.npy`` file;
* ``czo show RESULT A B --png FILE`` (:mod:`czo.cli.show`) -- colour-transfer picture of the
  map ``A -> B``; ``--curves --gt DIR`` for error curves against a dataset's ground truth;
* ``czo add RESULT NEW_MESH --maps ...`` (:mod:`czo.cli.add`) -- add a shape through the limit
  shape (:mod:`czo.sync.extend`);
* ``czo bench DATASET_DIR --init SET --out DIR`` (:mod:`czo.cli.bench`) -- methods side by
  side (:mod:`czo.evaluation.benchmark`).

"A B" always names the map ``A -> B`` (domain ``A``, codomain ``B``).  Map files follow
``docs/conventions.md``: ``{source}_{target}.map`` (or ``.npy``) is a point-wise map
``source -> target``, one line per source vertex giving its target vertex.  Bad input ends
the command with exit status 1 and one line ``czo: error: ...`` on stderr (library errors,
:mod:`czo.errors`, are turned into that line here); wrong usage with status 2.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import threading
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from tqdm import tqdm

from czo import __version__
from czo.cli import add, bench, export, show, sync

__all__ = ["main", "build_parser"]

_EXAMPLES = """\
examples:
  czo sync meshes/ --maps init_maps/ --map-base 0 --out result.npz
  czo sync meshes/ --auto --topology knn:4 --method czo-iso --k 20:100:5 --out result.npz
  czo sync meshes/ --landmarks landmarks/ --landmark-base 0 --out result.npz
  czo export result.npz cat0 cat1 --out cat0_cat1.map --base 1
  czo export result.npz --all --out maps/
  czo show result.npz cat0 cat1 --png cat0_cat1.png --texture checker
  czo show result.npz --curves --gt my_dataset/ --png curves.png
  czo add result.npz new/cat11.off --maps new_maps/ --map-base 0 --out result2.npz
  czo bench my_dataset/ --init WKSini_direct --methods zoomout,czo-iso --out bench_out/

Map files: {source}_{target}.map, one line per vertex of the source giving its image on the
target (0- or 1-based, say which with --map-base), or a .npy integer array.
See docs/cli.md for every option and docs/results.md for the result file format.
"""


def build_parser() -> argparse.ArgumentParser:
    """The ``czo`` argument parser: one sub-command per module of this package."""
    parser = argparse.ArgumentParser(
        prog="czo",
        description="Dense, cycle-consistent correspondences across a collection of 3-D\n"
        "triangle meshes (Consistent ZoomOut, Huang et al. SGP 2020).",
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"czo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in (sync, export, show, add, bench):
        command.register(sub)
    return parser


def _close_bars() -> None:
    # A bar left open by the failed step would share its line with the error message.
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


def _warn_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"czo: warning: {message}", file=sys.stderr)


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM or SIGHUP, so that cleanups run (``finally``
    blocks, :func:`czo.io.atomic.atomic_write` removing its temporary file) as for Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _terminate(signum: int, frame) -> None:
    # Once is enough: a second signal must not interrupt the cleanup the first one started.
    signal.signal(signum, signal.SIG_IGN)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signum)


@contextmanager
def _termination_raises() -> Iterator[None]:
    """While the block runs (main thread only), the first SIGINT raises KeyboardInterrupt and
    the first SIGTERM or SIGHUP :class:`Terminated`; repeats are ignored until it ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signals = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {sig: signal.signal(sig, _terminate) for sig in signals}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _stdout_gone() -> bool:
    """Whether stdout is a pipe whose reader has closed it (a broken pipe elsewhere, e.g. to
    a worker process, is an error like any other)."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poll.poll(0))
    except (OSError, ValueError, AttributeError):  # no file descriptor (redirected in-process)
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``czo`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    0 on success, 1 on bad input (one line ``czo: error: ...`` on stderr), 2 on wrong usage,
    130 after Ctrl-C (SIGINT) and 128 + N after signal N (SIGTERM: 143, SIGHUP: 129): an
    interrupted command leaves every file it was writing as it was before (atomic writes)
    and no temporary file behind.  141 (SIGPIPE), silently, when the reader of the output
    went away (``czo ... | head``), as other command-line tools do.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors
        return int(exc.code or 0)
    args.argv = argv
    with warnings.catch_warnings(), _termination_raises():
        warnings.showwarning = _warn_line
        try:
            return args.func(args)
        except (ValueError, OSError) as exc:
            if isinstance(exc, BrokenPipeError) and _stdout_gone():
                # Further output (and the interpreter's last flush) goes nowhere.
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return 128 + signal.SIGPIPE
            # ValueError covers every czo.errors.CZOError and CLIError.
            _close_bars()
            print(f"czo: error: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            _close_bars()
            print("czo: interrupted: no file was left half-written", file=sys.stderr)
            return 130
        except Terminated as exc:
            _close_bars()
            name = signal.Signals(exc.signum).name
            print(f"czo: terminated by {name}: no file was left half-written", file=sys.stderr)
            return 128 + exc.signum
