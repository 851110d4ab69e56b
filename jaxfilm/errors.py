"""Exceptions that name what is wrong with a user's input."""


class JaxfilmError(Exception):
    """Base class of every error jaxfilm raises on bad input."""


class MeshError(JaxfilmError, ValueError):
    """A mesh cannot be simulated as given (the message names the offending elements)."""


class SceneError(JaxfilmError, ValueError):
    """Unknown built-in scene or an out-of-range scene setting."""
