"""The recorder: taps any Zenoh key expressions and writes them to rerun (.rrd files and/or a live viewer).

Pure modules: rr_log (numpy in, rerun calls out), blueprint (viewer layout), decimate, snapshot (renders
an .rrd to PNG). sinks owns the file/gRPC sinks and their rotation; decode turns messages into arrays;
priority lowers the recorder's CPU priority; service.py is the thin Zenoh glue.

rerun-sdk 0.31.4 allocates with a built-in mimalloc 3.1.5 whose default purge delay (1 s) keeps the
pages rerun's busy threads free, so the RSS would grow with every MB written until the file is closed.
mimalloc reads its options when rerun is first imported, so the recorder sets a purge delay of 0 here,
before any of its modules imports rerun; an operator's own MIMALLOC_PURGE_DELAY wins. Together with the
periodic flushes (config `batcher.flush_every_s`) the RSS stays level while a file grows; the price is
page faults, ~2 % of a core at the demo's rates.
`PURGE_DELAY_SET` says whether it came in time (False: rerun was imported before services.recorder).
Importing rerun also starts threads that take glibc arenas of their own (3 of them), so the default
heap settings, the arena cap among them (node/heap.py), are applied here too, before
that import; the service applies its configured ones again when it opens.
"""

import os as _os
import sys as _sys

PURGE_DELAY_MS = "0"
PURGE_DELAY_SET = "rerun_bindings" not in _sys.modules
_os.environ.setdefault("MIMALLOC_PURGE_DELAY", PURGE_DELAY_MS)
if PURGE_DELAY_SET:
    from forksense.config import HeapSettings as _HeapSettings
    from node.heap import tune_heap as _tune_heap

    _tune_heap(_HeapSettings())
