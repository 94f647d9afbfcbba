"""Subcommands of the `rtctl` CLI, one module each (each has `register(subparsers)`)."""
