"""The error a bad configuration raises, wherever it is found (a config section's own check, a
method refusing a setting, ``build_config``): a user error, which the CLI turns into one line
and exit code 2."""


class ConfigError(ValueError):
    """A bad configuration value or override file (a user error: exit 2)."""
