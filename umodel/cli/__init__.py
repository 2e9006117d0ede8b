"""Command-line interface: ``umodel COMMAND ...`` (see :mod:`umodel.cli.main`)."""

from .main import main

__all__ = ["main"]
