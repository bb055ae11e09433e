"""The ``ibr-harness`` command line: a dispatcher that imports only the command it runs.

Each command is a module of this package (`COMMANDS` names them, with their one-line help) holding
``add_arguments(parser)`` and ``run(args) -> int``; `main` imports the chosen one and nothing else, so
``ibr-harness --help`` lists every command without loading any (NerfBaselines' lazy commands). Exit
statuses (`EXIT_CODES`): 0 ok, 1 a regression or a failed stress case (comparable, and worse), 2 bad
input or environment (one line on stderr: the problem and its fix), 130 interrupted (Ctrl-C or
SIGTERM). Only `ibr.errors.InputError` (`harness.errors.UserError`) and environment failures (a full
disk, a read-only folder, no memory) become exit 2; any other exception is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading

import harness
from harness.outputs.folders import ENVIRONMENT_ERRNOS
from harness.processes import INTERRUPTS, keep_freed_memory, quiet_openmp
from harness.render.variant import start_probes
from ibr.errors import InputError

__all__ = ["COMMANDS", "EXIT_CODES", "PROG", "build_parser", "interrupted", "main", "parse_args"]

PROG = "ibr-harness"
EXIT_CODES = {0: "ok", 1: "a regression or a failed stress case (comparable, and worse)",
              2: "bad input or environment (one line on stderr says what and how to fix it)",
              130: "interrupted (Ctrl-C or SIGTERM); finished outputs and cache entries are whole"}
"""The exit statuses of every command."""

COMMANDS = {
    "scenes": "list the built-in scenes",
    "render": "render a scene's nodes and ground-truth frames",
    "run": "score every strategy against ground truth and write a report",
    "check": "gate: compare a run with a committed baseline",
    "bench": "run time against error, synthesis against rendering, the paper's fps",
    "stress": "numerical stress cases (scale, distance, degenerate input, ...)",
    "place": "place nodes where a path needs them; write the scene TOML with them",
    "suite": "run a suite of scenes x paths x settings (or gate them all: suite check)",
    "export": "export nodes and a path's cameras as a nerfstudio, COLMAP or image dataset",
    "score": "score a view-synthesis method's images of a path against the same truth",
}
"""Every command (a module ``harness.cli.<name>``) and its help; add yours here."""


def _add_verbosity(p: argparse.ArgumentParser, *, default) -> None:
    """``-q`` and ``-v``, on the main parser and (``default`` SUPPRESS: not overriding it) on each command."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_true", default=default,
                       help="no progress bars and no Mitsuba warnings: results and errors only")
    group.add_argument("-v", "--verbose", action="count", default=default,
                       help="Mitsuba's warnings too (-vv: its info messages)")


def build_parser(command=None) -> argparse.ArgumentParser:
    """The argument parser: every command named with its help; ``command`` (a command module, or None)
    given its options."""
    epilog = "exit status: " + "; ".join(f"{code} {what}" for code, what in EXIT_CODES.items())
    parser = argparse.ArgumentParser(prog=PROG, description="IBR scene synthesis and ground-truth harness",
                                     epilog=epilog)
    parser.add_argument("--version", action="version", version=f"%(prog)s {harness.__version__}")
    _add_verbosity(parser, default=None)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help in COMMANDS.items():
        p = sub.add_parser(name, help=help, epilog=epilog)
        if command is not None and command.__name__ == f"{__name__}.{name}":
            command.add_arguments(p)
            p.set_defaults(run=command.run)
        _add_verbosity(p, default=argparse.SUPPRESS)
    return parser


def parse_args(argv) -> argparse.Namespace:
    """``argv`` parsed, with only the command it names imported and given its options."""
    # The first argument that names a command is the command, as long as the main parser's own
    # options (-q, -v, --version) take no value.
    name = next((a for a in argv if a in COMMANDS), None)
    command = None if name is None else importlib.import_module(f"{__name__}.{name}")
    args = build_parser(command).parse_args(argv)
    args.quiet, args.verbose = bool(args.quiet), args.verbose or 0
    return args


CALLBACK_MODULES = ("llvmlite",)
"""Packages whose Python code runs inside C callbacks (ctypes): an exception raised there is printed and
ignored, and the library is left in a broken state (numba's compiler then crashes the process)."""
REDELIVER_S = 0.05
"""How long a signal that arrived inside such a callback waits before it is delivered again."""


def _in_callback(frame) -> bool:
    while frame is not None:
        if any(f"{os.sep}{name}{os.sep}" in frame.f_code.co_filename for name in CALLBACK_MODULES):
            return True
        frame = frame.f_back
    return False


def _redeliver(signum: int) -> None:
    INTERRUPTS.redelivering, INTERRUPTS.redelivery = True, None
    os.kill(os.getpid(), signum)


def interrupted(signum, frame) -> None:
    """Ctrl-C and SIGTERM unwind the command (temporary files go, workers are shut down), but never from inside
    a C callback, where the exception would be lost: there the signal is sent again a moment later. Each is
    recorded (`harness.processes.INTERRUPTS`), so a KeyboardInterrupt dropped anyway (raised in a weakref or
    ``__del__`` callback) stops the command at its next safe point; a second one while the first is handled
    ends the process at once."""
    if INTERRUPTS.redelivering:
        INTERRUPTS.redelivering = False
    elif INTERRUPTS.pending:
        os.write(2, f"{PROG}: interrupted again; stopping at once\n".encode())
        os._exit(128 + signum)
    INTERRUPTS.pending = True
    if _in_callback(frame):
        INTERRUPTS.redelivery = threading.Timer(REDELIVER_S, _redeliver, (signum,))
        INTERRUPTS.redelivery.start()
        return
    raise KeyboardInterrupt


def _one_line(message: str) -> int:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the command line; returns the exit status (`EXIT_CODES`)."""
    quiet_openmp()  # before anything loads the OpenMP runtime (FLIP)
    keep_freed_memory()
    try:
        args = parse_args(sys.argv[1:] if argv is None else list(argv))
    except InputError as e:  # the environment the command's modules import in (ibr.jit: numba's variables)
        return _one_line(str(e))
    if getattr(args, "variant", "") is None:  # a command that picks the Mitsuba variant itself
        start_probes()
    INTERRUPTS.pending = INTERRUPTS.redelivering = False
    previous = {s: signal.signal(s, interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return args.run(args)
    except InputError as e:  # UserError included; any other ValueError is a bug and keeps its traceback
        return _one_line(str(e))
    except OSError as e:
        if e.errno not in ENVIRONMENT_ERRNOS:
            raise
        where = f" {e.filename}" if e.filename else ""
        return _one_line(f"cannot write{where}: {e.strerror}; free some space, fix the permissions or pass "
                         f"another --out / --cache-dir")
    except MemoryError:
        return _one_line("out of memory; lower face_resolution or resolution, or close other programs")
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; outputs written so far are complete, the cache keeps finished images",
              file=sys.stderr)
        return 130
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        INTERRUPTS.pending = False  # handled: a later command in this process starts afresh
