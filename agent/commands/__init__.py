"""Subcommands of the `envid` command line, one module each."""
