"""Exceptions raised by jaxfrac (all derive from :class:`JaxfracError`)."""


class JaxfracError(Exception):
    """Base class of jaxfrac's errors."""


class InputError(JaxfracError, ValueError):
    """A parameter or array given to jaxfrac is invalid (raised before any compilation)."""


class StabilityError(JaxfracError):
    """The time step is past the solver's stability bound, or a run went unstable."""


class BufferOverflowError(JaxfracError):
    """A recording buffer (curve points, break events, simultaneous cuts) was too small."""
