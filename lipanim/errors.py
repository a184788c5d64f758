"""Errors that reach the user as one line and a non-zero exit code."""


class InputError(Exception):
    """Bad input from the user: a file, an option or a setting. Message names the culprit.

    The CLI prints ``error: <message>`` on one line and exits with code 2.
    """


def in_file(path, problem: str) -> InputError:
    """An InputError for ``problem`` in file ``path`` ("<path>: <problem>")."""
    return InputError(f"{path}: {problem}")
