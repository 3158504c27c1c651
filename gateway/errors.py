"""The one error type a command turns into ``imu-gateway: error: …`` and exit status 2."""


class UserError(ValueError):
    """Something the user gave (a flag, a file, a device) that cannot be used; the message says what and where."""
