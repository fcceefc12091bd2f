"""The one exception type the CLI turns into a single clear line and exit code 2."""


class UserError(Exception):
    """Bad input from the user (file, key or value); the message names it."""
