"""The two kinds of failure a user can cause, each reported as one clear line.

``InputError``: a file or field is malformed (names the file, the field, what is wrong).
``AdjustmentError``: the input is well formed but the network cannot be adjusted as
specified (datum defect, points seen once, singular normals...), with the cause.
The command line turns both into one line on stderr and exit status 2.
"""


class InputError(ValueError):
    """Bad input: the message names the file, the field and what is wrong."""


class AdjustmentError(ValueError):
    """The network cannot be adjusted as specified; the message says why."""
