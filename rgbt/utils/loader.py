"""DataLoader helpers shared by the export and the channel statistics."""

from __future__ import annotations

from typing import Any

__all__ = ["pass_through"]


def pass_through(x: Any) -> Any:
    """``collate_fn`` for ``DataLoader(batch_size=None)`` that hands each sample on unchanged.

    A module-level function, so it pickles for spawned workers (a lambda would not).
    """
    return x
