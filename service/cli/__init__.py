"""The `scancell` command line (entry point :func:`main`)."""
from scancell.service.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
