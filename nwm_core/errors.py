"""User-facing errors.

Anything a user can fix (a bad file, a wrong shape, an out-of-range request) raises a
subclass of `NwmError` whose message names the file, field or step at fault. The CLI prints
it as one line; the ROS node returns it as `success=false, message=...`.
"""


class NwmError(ValueError):
    """A clear, actionable error about the user's input."""


class DataError(NwmError):
    """A dataset, image or bag that cannot be read as asked."""


class CheckpointError(NwmError):
    """A checkpoint that is missing, corrupt, untrusted or does not match its config."""


class RequestError(NwmError):
    """A request (candidates, horizons, images) that is malformed or over its limits."""


class Interrupted(NwmError):
    """A model call stopped between Euler steps because its server is shutting down (`Predictor.stop`)."""
