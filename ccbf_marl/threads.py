"""How many threads the compiled row loops use: one below ``MIN_ROWS`` rows, else numba's thread count
where that is safe. The compiled modules run their row loops in this many contiguous blocks of rows, one
per thread (``numba.prange``); the blocks are independent rows, so the result is the serial one exactly.

Why threads, and why only there: the training batch (``SwarmVecEnv`` at 1024 × 8) and one large swarm
(n = 1000) are row loops over thousands of independent rows (``scripts/bench_speed.py`` prints the
threads / one thread ratio at its largest batch), while below a few hundred rows a launch costs more than
the rows.

When it is not safe, the loops run serially, never wrongly:

* **fork.** GNU OpenMP (numba's ``omp`` layer, its default on Linux without TBB) aborts a forked child
  that launches threads when the parent had (numba: "fork() called from a process already using GNU
  OpenMP, this is unsafe"). Gymnasium's ``AsyncVectorEnv`` and ``multiprocessing`` fork by default on
  Linux, so a process that is not the one that launched the threads runs serially.
* **the layer.** numba's ``workqueue`` layer (no OpenMP or TBB on the machine) wakes its threads slowly
  and aborts on calls from two Python threads at once: where numba chose it, the loops run serially from
  then on.

``NUMBA_NUM_THREADS=1`` (or ``numba.set_num_threads(1)``) turns threads off; ``CCBF_THREADS=0`` does so for
this project alone.
"""

from __future__ import annotations

import os

MIN_ROWS = 512      # rows from which the row loops take threads (below, a launch costs more than the rows)

_state = {"pid": None, "layer": None, "off": os.environ.get("CCBF_THREADS", "").strip() == "0"}


def blocks(rows: int) -> int:
    """The number of blocks (threads) for a loop over ``rows`` independent rows (module docstring)."""
    if rows < MIN_ROWS or _state["off"]:
        return 1
    import numba  # (only the compiled modules call this, so numba is installed)

    count = numba.get_num_threads()
    if count < 2:
        return 1
    pid = os.getpid()
    if _state["pid"] is None:
        _state["pid"] = pid                # this process launches numba's threads
    return count if _state["pid"] == pid else 1


def launched() -> None:
    """Called after a threaded loop ran: numba has chosen its layer; keep threads only on a fast,
    thread-safe one (module docstring)."""
    if _state["layer"] is None:
        import numba

        _state["layer"] = numba.threading_layer()
        _state["off"] = _state["off"] or _state["layer"] == "workqueue"


def run(serial, threaded, rows: int, args: tuple):
    """``serial(*args)`` over ``rows`` rows, or ``threaded(blocks, *args)`` (the same loop in blocks of rows
    under ``numba.prange``) where :func:`blocks` gives more than one; returns what the loop returns."""
    if rows < MIN_ROWS:                   # (the usual small call: no second Python frame)
        return serial(*args)
    count = blocks(rows)
    if count == 1:
        return serial(*args)
    out = threaded(count, *args)
    launched()
    return out
