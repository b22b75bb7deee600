"""The preprocess service's Health counters and their kinds (forksense/contracts/counters.py)."""

from forksense.contracts.counters import DROP, INFO, REJECT, Counter, CounterTable

COUNTERS = CounterTable(
    Counter("metadata_queries", INFO, "sensor metadata fetched from .../info (on a new metadata hash)"),
    Counter("drop_no_metadata", DROP, "a range scan whose sensor metadata could not be had"),
    Counter("drop_malformed", REJECT, "a scan whose arrays do not decode"),
    Counter("drop_bad_scan", REJECT, "a scan the preprocessing refuses (shapes, NaN, metadata mismatch)"),
    Counter("frames_invalid", INFO, "frames published with valid=false (too few returns): still sent"),
)
