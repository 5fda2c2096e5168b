"""The plant emulator's exception tree."""


class PlantError(Exception):
    """Base of every error the plant emulator raises on purpose."""


class ParameterError(PlantError, ValueError):
    """A parameter, preset or input file is not what was expected."""


class LockstepTimeout(PlantError):
    """The controller did not answer a lockstep sample in time."""
