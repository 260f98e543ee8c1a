"""``uncertainty.search.pipeline.ahead``: results in order, the next batch computed while the caller works."""

import threading

import pytest

from uncertainty.search.pipeline import ahead


def test_results_come_in_order_and_complete():
    batches = [[i, i + 1] for i in range(7)]
    seen = [(batch, result) for batch, result in ahead(sum, batches)]
    assert seen == [(batch, sum(batch)) for batch in batches]
    assert list(ahead(sum, [])) == []
    assert list(ahead(sum, iter([[5]]))) == [([5], 5)]


def test_the_next_batch_runs_while_the_caller_holds_the_current_one():
    second_started = threading.Event()

    def work(batch):
        if batch == 1:
            second_started.set()
        return batch * 10

    results = []
    for batch, result in ahead(work, range(3)):
        if batch == 0:  # without the overlap, batch 1 would only start after this
            assert second_started.wait(timeout=10), "batch 1 did not start while the caller held batch 0"
        results.append(result)
    assert results == [0, 10, 20]


def test_an_error_in_a_batch_reaches_the_caller():
    def work(batch):
        if batch == 2:
            raise ValueError("bad batch 2")
        return batch

    with pytest.raises(ValueError, match="bad batch 2"):
        list(ahead(work, range(4)))
