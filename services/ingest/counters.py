"""The ingest area's Health counters and their kinds (forksense/contracts/counters.py)."""

from forksense.contracts.counters import DROP, INFO, Counter, CounterTable

COUNTERS = CounterTable(
    Counter("silent_periods", INFO, "times the sensor went silent for longer than silent_after_ms"),
    Counter("source_skipped", DROP, "frames the source dropped: incomplete (packets lost) or rendered late"),
    Counter("unrecordable", DROP, "`forksense record`: scans with no Ouster frame to write (point sources)"),
)
