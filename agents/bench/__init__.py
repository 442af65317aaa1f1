"""Benchmarks for `minifab bench ...`: each module defines `register(subparsers)`."""
