"""Command line: hsc-cosim run | study | analyze | live | experiment | view | pedal-check |
pedal-emulator | replay | net.

A thin shell over :mod:`hsc_cosim.api`: each command family's module parses its flags,
calls the API and prints. Bad input (a wrong scenario key, value, file, flag or output
directory) ends with one line on stderr naming the problem and exit status 2, never a
traceback. A session that fails while running (SUMO or the chain) writes what it
recorded, says where in one line and exits with status 1; Ctrl-C exits with 130 after
the same.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from hsc_cosim import __version__
from hsc_cosim.cli import lab, run, study
from hsc_cosim.cli.common import EPILOG, HelpFormatter, Parser, UsageError, as_flags, fail, warn
from hsc_cosim.scenario.schema import ScenarioError

FAMILIES = (run, study, lab)
"""The command families, each a module with ``add_commands``."""


def parser() -> argparse.ArgumentParser:
    """Every command's parser; a command's ``handler`` runs it."""
    p = Parser(
        prog="hsc-cosim",
        description=__doc__.split("\n\n")[0],
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"hsc-cosim {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def cmd(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text, formatter_class=HelpFormatter)

    for family in FAMILIES:
        family.add_commands(cmd)
    return p


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM as Ctrl-C: the session writes what it recorded and the command exits 130."""
    raise KeyboardInterrupt


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """The API's warnings as the command line's one-line warnings."""
    warn(as_flags(str(message)))


def main(argv: list[str] | None = None) -> int:
    """Run a command; bad input is one line on stderr and exit status 2."""
    import signal

    previous = None
    try:
        args = parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        if args.command != "view":  # the view ends on SIGTERM itself, with its count
            previous = signal.signal(signal.SIGTERM, _interrupt)
        from hsc_cosim.session.record import SessionError
        from hsc_cosim.studies.plan import StudyError

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always", UserWarning)
                warnings.showwarning = _show_warning
                return args.handler(args)
        except (ScenarioError, StudyError, UsageError) as err:
            return fail(as_flags(str(err)))
        except SessionError as err:  # the session failed while running: not the input
            print(f"hsc-cosim: error: {err}", file=sys.stderr)
            return 1
    except ValueError as err:  # a file or value the command cannot use (one line)
        return fail(str(err).splitlines()[0] if str(err) else type(err).__name__)
    except RuntimeError as err:  # SUMO or netconvert refused the network
        print(f"hsc-cosim: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:  # an output directory or file that cannot be used
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        return fail(f"{where}{err.strerror or err}")
    except KeyboardInterrupt:
        print("hsc-cosim: interrupted; what was recorded is written", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
