"""escher's exceptions: one small hierarchy, messages that say what was expected."""


class EscherError(Exception):
    """Base of every error escher raises on purpose."""


class ConfigError(EscherError):
    """A setting, a file or a command-line value is not what it must be."""


class DecodeError(EscherError):
    """A payload is not a valid message of the expected schema."""


class StackError(EscherError):
    """A stack (compose) file is malformed or cannot be run."""
