"""Interpreter settings for the executor's soft-real-time setpoint stream, set for the length of
a flight and put back afterwards.

* GIL switch interval: Python hands the GIL between threads every 5 ms by default, so a receive
  or source thread busy in Python could hold the control thread that long past its tick;
  ``GIL_SWITCH_INTERVAL_S`` bounds it.
* Garbage collector: a full (generation 2) collection walks every container object of the
  process while holding the GIL. In a process with torch and a large heap that is 0.2-0.55 s on
  the shared 2-core machines (measured with ``gc.callbacks`` in the test process), long enough to
  silence the stream past PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s at the tests' 2x
  clock). ``gc.freeze`` moves everything alive before the flight into the permanent generation,
  which collections skip; collections during the flight only walk what the flight allocated.
  Reference counting still frees most objects at once; only cycles wait for a collection.
  Measured over the whole pytest suite (``tools/bench/gc_pauses.py``): gen-2 pauses of
  0.39-0.55 s inside the end-to-end flights without the freeze, a longest collection of 4.1 ms
  inside any flight with it (docs/BENCHMARKS.md).
"""

from __future__ import annotations

import gc
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

GIL_SWITCH_INTERVAL_S = 0.0005

_lock = threading.Lock()
_flights = 0                          # blocks entered and not yet left, in this process
_saved: tuple[float, bool] = (0.0, False)  # (switch interval before, whether we froze)


@contextmanager
def realtime_interpreter() -> Iterator[None]:
    """For the ``with`` block: the short GIL switch interval, and the objects alive at entry
    frozen out of garbage collection (garbage is collected first, so none is frozen). Both are
    put back at exit. Blocks may overlap (two executors in one process): the first entry sets
    them, the last exit puts them back. Objects are not unfrozen if something else had frozen
    objects before (``gc.unfreeze`` would unfreeze those too)."""
    global _flights, _saved
    entered = False
    try:
        with _lock:
            if _flights == 0:
                freeze = gc.isenabled() and gc.get_freeze_count() == 0
                _saved = (sys.getswitchinterval(), freeze)  # before acting: an interrupt still restores
                _flights, entered = 1, True
                sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
                if freeze:
                    gc.collect()
                    gc.freeze()
            else:
                _flights, entered = _flights + 1, True
        yield
    finally:
        if entered:
            with _lock:
                _flights -= 1
                if _flights == 0:
                    switch_interval, froze = _saved
                    sys.setswitchinterval(switch_interval)
                    if froze:
                        gc.unfreeze()
