"""Typed errors of envid. Each carries a message a user can act on."""


class EnvidError(Exception):
    """Base class of every error envid raises on purpose."""


class ConfigError(EnvidError):
    """A config, world, robot profile or map file is malformed.

    The message names the file, the key and what was expected.
    """

    def __init__(self, source: str, key: str, expected: str):
        self.source = source
        self.key = key
        self.expected = expected
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {expected}")


class MapError(EnvidError):
    """A landmark map violates its invariants (names the landmark and the fault)."""


class DatabaseError(EnvidError):
    """The environment database cannot be opened or used; it is left untouched."""


class LinkLost(EnvidError):
    """The link to the robot (or emulator) went away."""


class FrameError(EnvidError):
    """Input handed to the vision pipeline is not an image."""
