"""The ``occbench`` command line. The only layer that prints, reads environment variables or exits.

Library errors (:class:`occbench.errors.OccbenchError`) become one line per problem on stderr and exit
status 2, never a traceback. Each command group lives in its own module with a ``register(cli, data)``
function, listed in ``COMMAND_MODULES``.
"""

from __future__ import annotations

import importlib
import sys

import click

from occbench._version import __version__
from occbench.cli._shared import OccbenchGroup, Terminated, report_error
from occbench.errors import OccbenchError

#: modules that add commands; each defines ``register(cli: click.Group, data: click.Group) -> None``
COMMAND_MODULES: tuple[str, ...] = (
    "occbench.cli.eval_cmd",
    "occbench.cli.data_cmd",
    "occbench.cli.synth_cmd",
    "occbench.cli.baseline_cmd",
    "occbench.cli.leaderboard_cmd",
    "occbench.cli.submit_cmd",
    "occbench.cli.stats_cmd",
)


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


@click.group(cls=OccbenchGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="occbench")
def cli() -> None:
    """occbench: standardized evaluation of monocular 3D semantic occupancy (NYUv2, Occ-ScanNet)."""


@cli.group(cls=OccbenchGroup)
def data() -> None:
    """Data sets: prepare, check and synthesize ground truth in the official layouts."""


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(cli, data)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point (SIGTERM becomes :class:`Terminated`, handled as Ctrl-C is)."""
    import signal

    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        cli.main(args=argv, prog_name="occbench")
    except OccbenchError as exc:  # errors raised while parsing (callbacks) end up here
        report_error(exc)
        sys.exit(exc.exit_status)
