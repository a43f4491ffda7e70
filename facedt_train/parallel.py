"""Forked worker pool of the trainings.

Work is split over ``workers`` forked processes; each item's result depends only on the item, so
the output is identical for any number of workers. Large inputs (images, the ICT model) are put
in :data:`SHARED` before the pool forks, so the workers inherit them instead of receiving copies.
"""

from __future__ import annotations

import multiprocessing

import cv2

__all__ = ["SHARED", "pmap", "chunks", "shared"]

#: inputs of the worker functions, set by :func:`shared` around a :func:`pmap`
SHARED: dict = {}


def _pool(workers: int):
    return multiprocessing.get_context("fork").Pool(workers, initializer=cv2.setNumThreads,
                                                    initargs=(1,))


def pmap(func, items, workers: int) -> list:
    """[func(item) for item in items], over ``workers`` processes when > 1 (order kept)."""
    items = list(items)
    if workers <= 1 or len(items) < 2:
        return [func(it) for it in items]
    with _pool(workers) as pool:
        return pool.map(func, items, chunksize=max(1, len(items) // (8 * workers)))


def chunks(n: int, size: int = 256) -> list:
    """[(a, b), ...] ranges covering 0..n-1 in blocks of ``size``."""
    return [(a, min(a + size, n)) for a in range(0, n, size)]


class shared:
    """``with shared(key=value, ...):`` puts the values in :data:`SHARED` and removes them after."""

    def __init__(self, **values):
        self.values = values

    def __enter__(self):
        SHARED.update(self.values)
        return SHARED

    def __exit__(self, *exc):
        for k in self.values:
            SHARED.pop(k, None)
        return False
