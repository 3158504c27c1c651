"""The error types a command turns into ``imu-gateway: error: …`` and exit status 2."""

from fusion.validation import InputError


class UserError(InputError):
    """Something the user gave (a flag, a file, a device) that cannot be used; the message says what and where."""


class EndpointError(UserError):
    """An output URL that does not parse or cannot be opened (a socket, or a tlog file)."""
