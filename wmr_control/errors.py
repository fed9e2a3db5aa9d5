"""The project's exception hierarchy.

Every error says what is wrong and what to change. Invalid input raises a subclass of
ValueError, a fault at run time a subclass of RuntimeError, so callers that only know the
built-in types still catch them.
"""


class WmrError(Exception):
    """Base class of every error this package raises on purpose."""


class InvalidParameterError(WmrError, ValueError):
    """A parameter is out of its range, of the wrong type, or not finite."""


class TrajectoryError(WmrError, ValueError):
    """A trajectory cannot be built from what was given (e.g. a malformed CSV file)."""


class InvalidCommandError(WmrError, ValueError):
    """A command (velocity, torque, duty) is not finite or outside its limits."""


class ControlFault(WmrError, RuntimeError):
    """Something went wrong while running: the motors must stop."""


class RecordingError(WmrError, RuntimeError):
    """A recording cannot be written (unwritable path, disk full) or read back."""


class MeasurementError(WmrError, RuntimeError):
    """A measurement a run needs did not come (an external pose source is silent)."""


class IdentificationError(WmrError, ValueError):
    """The data cannot identify the parameters (too little excitation, too few samples)."""
