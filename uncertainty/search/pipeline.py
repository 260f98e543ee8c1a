"""Overlap the simulations of the next batch with the processing of the current one.

The compiled roll-outs run outside Python's interpreter lock, on their own
threads; while they run, the caller's numpy work on the previous batch (the
envelope updates, the tests of each stage) can use the core they leave idle.
"""

from concurrent.futures import ThreadPoolExecutor


def ahead(function, batches):
    """Yield ``function(batch)`` for each batch in order, computing the next one in the background.

    Parameters
    ----------
    function : callable
        Must not depend on what the caller does with earlier results (it runs
        one batch ahead of the caller), e.g. a simulation of given points.
    batches : iterable

    Yields
    ------
    (batch, result) in the order of ``batches``.
    """
    iterator = iter(batches)
    with ThreadPoolExecutor(1) as pool:
        try:
            batch = next(iterator)
        except StopIteration:
            return
        pending = pool.submit(function, batch)
        for following in iterator:
            upcoming = pool.submit(function, following)
            yield batch, pending.result()
            batch, pending = following, upcoming
        yield batch, pending.result()
