"""The one exception hierarchy of bfc (STYLE 7). Every error a user can meet is named here."""


class BfcError(Exception):
    """Base of every bfc error."""


class ConfigurationError(BfcError):
    """A bad option or configuration value."""


class UnknownVariantError(ConfigurationError):
    """A critic variant name that is not registered."""


class UnknownSensingError(ConfigurationError):
    """A sensing mode name that is not known."""


class ProtocolError(BfcError):
    """A message that is malformed, foreign, of another version or out of range."""


class StorageError(BfcError):
    """The results database cannot be used (locked, damaged, foreign schema)."""


class RunStateError(BfcError):
    """A run cannot proceed (for example its checkpoint does not match its config)."""


class NotNamedError(BfcError):
    """The first coordinator does not know this joined process (it restarted): join again."""
