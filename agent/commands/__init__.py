"""Subcommands of the `envid` command line, one module each: the composition roots.

Each builds what its job needs (drivers, the emulator, the runtime, offline tools) and hands
the pieces to each other; this is the only room that may import every other one. No
algorithm lives here: a subcommand parses its options, wires, runs and reports.
"""
