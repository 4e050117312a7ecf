"""The exception tree of gather3d.

Gather3dError
 +-- ConfigError      bad configuration, scenario, option or input file
 +-- ProtocolError    a message that cannot be decoded or is not allowed
 +-- TransportError   Zenoh could not be opened, reached or answered in time
 +-- LogError         the event log could not be written: the run's record is incomplete
"""

from __future__ import annotations


class Gather3dError(Exception):
    """Base of every error gather3d raises on purpose."""


class ConfigError(Gather3dError):
    """A configuration value, scenario or input is invalid; the message names it."""


class ProtocolError(Gather3dError):
    """A message is malformed, of the wrong version or type, or holds bad values."""


class TransportError(Gather3dError):
    """The transport failed: a session did not open, a peer did not answer in time."""


class LogError(Gather3dError):
    """The event log could not be written (a full disk, a bad event): the run's record has a hole."""
