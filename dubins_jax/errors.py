"""The package's own exception types (the bottom layer: imports nothing of the package)."""


class ConfigError(ValueError):
    """A bad configuration value: `str(err)` is the one line shown to the user."""
