"""Exception types that the command line turns into one clear line."""


class NerfLocBenchError(Exception):
    """Base class of every error the toolkit raises on purpose (bad input, failed run).

    The CLI prints ``str(error)`` as one line and exits with status 1.
    """


def one_line(exc: BaseException, limit: int = 300) -> str:
    """``exc`` as one short line: a :class:`NerfLocBenchError`'s own message, else
    ``"TypeName: reason"`` with the reason's first line (of torch's long ``weights_only``
    refusal, just its reason, e.g. ``Unsupported global: GLOBAL x.Y was not an allowed
    global by default``)."""
    text = str(exc)
    if text.startswith("Weights only load failed"):
        # torch's refusal is paragraphs of advice around one specific reason: keep the reason
        body = text.split("Check the documentation", 1)[0]
        marker = "WeightsUnpickler error:"
        if marker in body:
            body = body.split(marker, 1)[1]
        else:
            body = ([p for p in body.split("\n\n") if p.strip()] or [body])[-1]
        text = " ".join(body.split()).split(". ", 1)[0].rstrip(".")
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    msg = lines[0] if lines else ""
    if not isinstance(exc, NerfLocBenchError):
        msg = f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
    return msg if len(msg) <= limit else msg[:limit - 3] + "..."
