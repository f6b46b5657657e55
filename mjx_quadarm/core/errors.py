"""The package's input error: bad input ends with one line naming the field and exit status 2."""


class SpecError(ValueError):
    """A spec, flag or file that cannot be used; the message starts with the field's name."""
