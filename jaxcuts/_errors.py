"""The one exception type of bad input, in a module every other module can import without cycles."""

from __future__ import annotations


class SceneError(ValueError):
    """A scene (file or arrays), a parameter or an option is broken, incomplete or out of range.

    The message is one line and names the file (when there is one) and the field.
    """
