"""Everything that touches the outside: the MAVLink link, cameras, the console port, the emulator."""
