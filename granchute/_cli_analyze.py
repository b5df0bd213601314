"""Former home of ``granchute analyze``; the command now lives in :mod:`granchute.cli.analyze`."""

from granchute.cli.analyze import add_arguments, run

__all__ = ["add_arguments", "run"]
