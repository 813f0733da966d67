"""The one error tree of boomstate. Every error the user can cause is a BoomstateError."""


class BoomstateError(Exception):
    """Base of all errors boomstate raises on purpose; the CLI turns these into exit code 2."""


class ConfigError(BoomstateError):
    """A configuration or parameter file is missing a key or holds a bad value."""


class RecordingError(BoomstateError):
    """A recording (MCAP or CSV) cannot be read or written, or its content is invalid."""


class DriverError(BoomstateError):
    """A sensor source failed to start or to read."""


class ObserverError(BoomstateError):
    """An observer cannot be built or has diverged."""
