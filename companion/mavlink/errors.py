"""The MAVLink layer's exceptions: one for mistakes a user can fix (an endpoint URL, a key file), one
for a dialect XML that cannot be generated.

The layer depends on nothing else of ours, so it does not raise the world model's `UserError`; the
`sm2p` entry point treats both alike: one line on stderr naming the flag, exit code 2.
"""


class InputError(Exception):
    """A user-facing input problem of the MAVLink layer. The message names the flag and the value."""


class DialectError(RuntimeError):
    """The dialect XML could not be turned into a module (invalid XML, missing include)."""
