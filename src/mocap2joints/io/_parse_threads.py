"""Threads parsing the blocks of :func:`mocap2joints.io.stream.read_body` (not public API).

:func:`parse_threads` is also importable from :mod:`mocap2joints.io.stream`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

__all__ = ["THREADS", "parse_threads", "parsed"]


#: Threads parsing blocks at once in ``read_body`` (see :func:`parse_threads`).
THREADS: ContextVar[int] = ContextVar("parse_threads", default=1)


@contextmanager
def parse_threads(n: int) -> Iterator[None]:
    """Parse the blocks of :func:`~mocap2joints.io.stream.read_body` in ``n`` threads here.

    The compiled parser releases the GIL, so a reader whose process has idle cores
    (the parent of ``convert --jobs``, before its workers have data) reads faster;
    the result is the same: blocks are parsed out of order but stored in order, and a
    block the fast parser declines is parsed again cell by cell in its turn, as
    with one thread.
    """
    token = THREADS.set(max(1, int(n)))
    try:
        yield
    finally:
        THREADS.reset(token)


def parsed(chunks: Iterator[bytes], fast, threads: int) -> Iterator[tuple[bytes, Any]]:
    """``(chunk, fast(chunk))`` in order; ``threads`` > 1 parses a few blocks ahead."""
    if threads <= 1:
        for chunk in chunks:
            yield chunk, fast(chunk)
        return
    from concurrent.futures import ThreadPoolExecutor

    ahead: deque = deque()
    with ThreadPoolExecutor(threads, thread_name_prefix="m2j-parse") as ex:
        try:
            for chunk in chunks:
                ahead.append((chunk, ex.submit(fast, chunk)))
                if len(ahead) > threads:  # bounded: the memory stays a few blocks
                    c, fut = ahead.popleft()
                    yield c, fut.result()
            while ahead:
                c, fut = ahead.popleft()
                yield c, fut.result()
        finally:
            for _, fut in ahead:
                fut.cancel()
