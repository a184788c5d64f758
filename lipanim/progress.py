"""Progress bars for long work: rich, on stderr, transient; silent when not a terminal."""

from contextlib import contextmanager


@contextmanager
def progress(wanted: bool, total: int | None, label: str):
    """``with progress(True, n, "tracking") as advance: advance()`` once per unit of work."""
    bar = None
    if wanted:
        from rich.console import Console
        from rich.progress import Progress

        console = Console(stderr=True)
        if console.is_terminal:
            bar = Progress(console=console, transient=True)
    if bar is None:
        yield lambda: None
        return
    bar.start()
    task = bar.add_task(label, total=total or None)
    try:
        yield lambda: bar.advance(task)
    finally:
        bar.stop()


def counting(items, advance):
    """``items``, calling ``advance()`` as each is taken (a progress bar's step)."""
    for item in items:
        if advance is not None:
            advance()
        yield item
