"""Subcommands of the `minifab` CLI: each module defines `register(subparsers)`."""
