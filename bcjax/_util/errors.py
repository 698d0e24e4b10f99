"""bcjax's exceptions: one root class, ``BcjaxError``, that every error bcjax raises derives from.

Each also derives from the built-in exception a caller would expect (``ValueError`` for a bad
argument, ``FileNotFoundError`` for a missing file), so ``except ValueError`` keeps working; ``except
bcjax.BcjaxError`` catches everything bcjax raises on purpose. Messages name the argument or flag.
"""


class BcjaxError(Exception):
    """The root of every error bcjax raises on purpose."""


class InvalidArgumentError(BcjaxError, ValueError):
    """An argument, flag or input value is wrong; the message names it and what was expected."""


class MissingFileError(BcjaxError, FileNotFoundError):
    """A file or folder that bcjax was asked to read does not exist."""


class InvalidTypeError(BcjaxError, TypeError):
    """An argument has the wrong type."""
