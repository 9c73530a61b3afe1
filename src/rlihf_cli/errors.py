"""The one exception that means "the user gave us something wrong" (exit code 2)."""


class BadInput(Exception):
    """Bad input or usage. The message is one sentence naming the file, option or value."""
