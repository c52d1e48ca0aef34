"""The exception types of inhand.

Every error a user can cause or meet names what was wrong and, where it can, what to do.
They subclass built-ins so that callers who only know ``ValueError`` or ``ConnectionError``
still catch them.
"""

from __future__ import annotations


class InhandError(Exception):
    """Base of every error raised on purpose by inhand."""


class WireError(InhandError, ValueError):
    """A message received from the network could not be decoded.

    The only exception :mod:`inhand.common.wire` decoders raise, whatever the bytes were.
    """


class ConfigError(InhandError, ValueError):
    """A configuration file is missing, malformed or out of range; the message names file and key."""


class KeyNameError(InhandError, ValueError):
    """A rig or sensor name cannot be used in a Zenoh key expression."""


class UsageError(InhandError, ValueError):
    """A command-line argument is invalid; the message says which and what is allowed."""
