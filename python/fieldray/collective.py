"""What every part of fieldray that runs over MPI ranks shares: the ranks'
agreement on a failure (so that no rank waits in a collective for one that
raised) and on the arguments they were given, and sums over the ranks that
are the same bits on every rank."""

from __future__ import annotations

import numpy as np


def sum_in_rank_order(comm, value):
    """``value`` (a number, or numbers: a sequence or array) summed over the
    ranks of ``comm`` in rank order, so that the result does not depend on
    message timing and is the same on every rank: a float, or a float64
    array."""
    parts = comm.allgather(value)
    if np.ndim(value) == 0:
        return float(sum(float(p) for p in parts))
    total = np.array(parts[0], np.float64)
    for p in parts[1:]:
        total = total + np.asarray(p, np.float64)
    return total


def check_same_everywhere(comm, given, what: str) -> None:
    """Every rank must render the same thing: ``given`` (what this rank was
    given, comparable) against every other rank's; a ``ValueError`` on every
    rank naming the first that differs from rank 0 (a collective)."""
    everyone = comm.allgather(given)
    for r, theirs in enumerate(everyone):
        if theirs != everyone[0]:
            raise ValueError(f"{what}: rank {r} was given a different volume or options "
                             f"than rank 0 (start every rank with the same arguments)")


def raise_if_any_failed(comm, error: BaseException | None, failure: type,
                        own=(ValueError, OSError, MemoryError)) -> None:
    """Every rank learns whether any rank failed (a collective: every rank
    calls it). The first failing rank's error is raised on every rank: as
    itself on that rank when it is one of ``own`` (bad input, a damaged
    store), else as ``failure`` naming the rank."""
    errors = comm.allgather(None if error is None else f"{type(error).__name__}: {error}")
    failed = [(r, m) for r, m in enumerate(errors) if m is not None]
    if failed:
        r, m = failed[0]
        if error is not None and r == comm.Get_rank() and isinstance(error, own):
            raise error
        raise failure(f"rank {r} failed: {m}")
