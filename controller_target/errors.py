"""The controller target's exception tree."""


class ControllerError(Exception):
    """Base of every error the controller target raises on purpose."""


class ConfigError(ControllerError, ValueError):
    """A gain, controller type or reference setting is not what was expected."""
