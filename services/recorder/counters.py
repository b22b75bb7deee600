"""The recorder's Health counters and their kinds (forksense/contracts/counters.py).

`sink:*` are the sinks' own tallies (services/recorder/sinks.py) copied into Health.
"""

from forksense.contracts.counters import DROP, INFO, REJECT, Counter, CounterTable

COUNTERS = CounterTable(
    Counter("received:{stream}", INFO),
    Counter("logged:{stream}", INFO),
    Counter("decimated:{stream}", INFO, "left out on purpose by the decimation settings"),
    Counter("invalid:{stream}", INFO, "a message marked invalid: recorded all the same"),
    Counter("no_stamp:{stream}", INFO, "a message without a capture stamp: logged at its arrival time"),
    Counter("shed:{stream}", DROP, "not recorded: the sink was behind and the recorder shed load"),
    Counter("dropped:{stream}", DROP, "sequence gaps: messages the recorder never received"),
    Counter("sink_paused", DROP, "not recorded: no room to write (the sink is paused)"),
    Counter("unknown_key", REJECT, "a key that no stream of the table matches"),
    Counter("sink:files", INFO),
    Counter("sink:rotations", INFO),
    Counter("sink:deleted", INFO, "finished files removed by retention"),
    Counter("sink:delete_errors", INFO, "finished files retention could not remove"),
    Counter("sink:flushes", INFO),
    Counter("sink:behind", INFO, "times the recorder began shedding (the sheds are counted per stream)"),
    Counter("sink:flush_errors", DROP, "flushes that failed: what they held is lost"),
    Counter("sink:sink_errors", DROP, "writes that failed"),
)
