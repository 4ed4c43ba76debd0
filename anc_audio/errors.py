"""One exception hierarchy for anc-audio.

The command line turns every :class:`AncError` into a one-line message
``anc-audio: error: ...`` and a non-zero exit status; anything else is a bug
and keeps its traceback.
"""


class AncError(Exception):
    """Base class of every error that anc-audio reports to its user."""


class RigError(AncError):
    """A rig file is malformed or inconsistent; the message names file and key."""


class SceneError(AncError):
    """A scene cannot be computed (bad geometry, missing solver, bad cache)."""


class DeviceError(AncError):
    """An audio device cannot be found, opened or configured."""


class CalibrationError(AncError):
    """A calibration is missing, refused by a quality gate or does not match its rig."""


class ControlError(AncError):
    """The controller cannot be built or has to stop."""
