"""Progress bars for long loops (tqdm): one setup for the run's steps and the fit's
iterations, a widget in notebooks and text in a terminal."""

from __future__ import annotations

__all__ = ["bar"]


def bar(show: bool, total: int, *, desc: str, unit: str, initial: int = 0):
    """A tqdm bar over ``total`` units starting at ``initial``, or None when not ``show``
    (callers skip their updates then; tqdm is imported only when a bar is shown)."""
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=True)
