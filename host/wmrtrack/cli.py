"""The `wmrtrack` command: its parser, with a module per command group under commands/
(simulation, evaluation, board operation, captures), each registering its own
subcommands, as git-style tools keep theirs; and `main`, which runs one and turns the
errors a user can cause into one line and an exit status."""

from __future__ import annotations

import argparse
import difflib
import logging
import os
import re
import sys

import shtab

from .analysis.runio import RunFileError
from .boards.capture import CaptureError
from .children import stop_on_termination
from .commands import board, captures, evaluation, simulation
from .commands.common import board_errors
from .config import ConfigError
from .sil import CoreBuildError
from .hil.bus import HilBuildError, MachineStop
from .hil.image import ImageError
from .hil.machine import BoardPinsError
from .hil.session import HilError
from .proto.keys import KeyError_
from .proto.messages import PROTO_VERSION, SCHEMA_HASH
from .version import __version__

#: the command groups, in the order `wmrtrack --help` lists their subcommands
GROUPS = (simulation, evaluation, board, captures)

EXIT_CODES = """exit status:
  0    done, every check passed
  1    a check failed (lockstep, replay or pil found a mismatch), or the board
       faulted, refused a command or did not answer
  2    bad input or usage: an option, a scenario or run file, a capture, a key,
       a parameter out of range, a port that cannot be opened
  130  interrupted (Ctrl-C; `run` stops the board first)
  141  the reader of the output went away (a closed pipe)"""


class _Parser(argparse.ArgumentParser):
    """argparse, with a mistake told where it was made: an unknown option of a subcommand
    is refused by that subcommand (its usage, not the top level's) with the closest of its
    options, and an unknown subcommand or choice with the closest one."""

    _given: list[str] = []

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)
        namespace, extras = super().parse_known_args(args, namespace)
        options = [a for a in extras if a.startswith("-") and a != "-"]
        if options and self._subparsers is None:          # a subcommand's own parser (or one without any)
            self._unknown(options[0])
        return namespace, extras

    def _unknown(self, option: str) -> None:
        word = option.split("=", 1)[0]
        close = difflib.get_close_matches(word, [o for o in self._option_string_actions if o.startswith("--")],
                                          n=1, cutoff=0.6)
        self.error(f"unrecognized option {word}" + (f" (did you mean {close[0]}?)" if close else ""))

    def error(self, message):
        if message.startswith("the following arguments are required") and self._subparsers is None:
            # a misspelt option is the likelier mistake (`sim --scenarios paper`): say that first
            known = list(self._option_string_actions)
            for a in self._given:
                word = a.split("=", 1)[0]
                if word.startswith("--") and not any(k.startswith(word) for k in known):
                    self._unknown(word)
        m = re.match(r"argument (\S+): invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            choices = [c.strip().strip("'") for c in m.group(3).split(",")]
            close = difflib.get_close_matches(m.group(2), choices, n=1, cutoff=0.6)
            if close:
                message += f"; did you mean {close[0]}?"
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="wmrtrack", description="Double closed-loop WMR tracker "
                 "(Yang et al. 2020): golden model, simulator and tools.",
                 epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-v", "--verbose", action="count", default=0, help="say what the command does: files "
                    "written, ports opened, retries, children started (-vv: more)")
    ap.add_argument("--version", action="version", help="print the version (the firmware built from this tree "
                    "reports the same in HELLO) and the protocol, then exit",
                    version=f"wmrtrack {__version__} (firmware {__version__}, protocol {PROTO_VERSION}, "
                    f"schema {SCHEMA_HASH:08x})")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser = sub.add_parser

    def with_verbose(*a, **k):
        """Every subcommand takes -v too, beside its --quiet (`wmrtrack sim -v ...`)."""
        p = add_parser(*a, **k)
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                       help="say what the command does (files, ports, retries); -vv: more")
        return p
    sub.add_parser = with_verbose

    for group in GROUPS:
        group.register(sub)

    p = sub.add_parser("completion", help="the shell completion script for bash or zsh, printed (install: "
                       "wmrtrack completion bash > ~/.local/share/bash-completion/completions/wmrtrack; zsh: "
                       "wmrtrack completion zsh > ~/.zfunc/_wmrtrack with ~/.zfunc on fpath)")
    p.add_argument("shell", choices=("bash", "zsh"), help="the shell the script is for")
    p.set_defaults(fn=_cmd_completion)
    return ap


def _cmd_completion(args) -> int:
    print(shtab.complete(build_parser(), shell=args.shell), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(format="wmrtrack: %(message)s", stream=sys.stderr,
                        level=logging.WARNING - 10 * min(args.verbose, 2))
    stop_on_termination()
    try:
        return args.fn(args)
    except MachineStop as exc:
        print(f"wmrtrack: the HIL machine stopped: {exc}", file=sys.stderr)
        return 1
    except (HilError, HilBuildError, ImageError, BoardPinsError) as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`wmrtrack sim --json | head`): nothing more to say, and
        # Python's own flush at exit must not complain either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except board_errors() as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 1
    except (ConfigError, RunFileError, FileNotFoundError, CoreBuildError, CaptureError, KeyError_, OSError,
            RuntimeError) as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:            # Ctrl-C, or SIGTERM / SIGHUP (children.Terminated)
        return 128 + getattr(exc, "signum", 2)


if __name__ == "__main__":
    sys.exit(main())
