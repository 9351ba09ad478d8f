"""Exception types that the command line turns into one clear line."""


class NerfLocBenchError(Exception):
    """Base class of every error the toolkit raises on purpose (bad input, failed run).

    The CLI prints ``str(error)`` as one line and exits with status 1.
    """
