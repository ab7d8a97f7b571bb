"""The one exception type the toolkit raises for bad input.

The CLI turns it into a single ``error: ...`` line; library users can catch it.
"""


class HeliosError(ValueError):
    """Bad input or a bad artifact: the message names the problem and the fix."""
