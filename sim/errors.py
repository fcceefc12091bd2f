"""Errors of the simulation layer that the CLI names without importing the engines."""


class EngineVersionError(RuntimeError):
    """The installed Newton or Warp is not the version sim/newton_compat.py was written against."""
