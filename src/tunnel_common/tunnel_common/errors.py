"""Errors that mean "the user's input is wrong": the CLI and the nodes turn them into one
clear line on stderr and exit status 2, never a traceback."""


class InputError(ValueError):
    """Bad user input (a file, a parameter, a message layout). The message is one line."""


class ParameterError(InputError):
    """A parameter value that is missing, malformed or impossible."""
