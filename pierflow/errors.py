"""Errors that mean "your input is wrong": the command line prints them without a traceback."""


class PierflowError(Exception):
    """Base class: bad input (files, arguments) that a user can fix; the message says how."""
