"""The inference service's Health counters and their kinds (forksense/contracts/counters.py).

`pair:*` are the pairer's own tallies (services/inference/pairing.py) copied into Health.
"""

from forksense.contracts.counters import DROP, INFO, REJECT, Counter, CounterTable

COUNTERS = CounterTable(
    Counter("skip_invalid:{sensor}", REJECT, "a Frame marked invalid upstream: not inferred"),
    Counter("skip_spec_mismatch:{sensor}", REJECT, "a Frame packed for another input spec than the model's"),
    Counter("skip_malformed:{sensor}", REJECT, "a Frame whose input tensor does not unpack"),
    Counter("batch_errors", DROP, "batches the model failed on: their frames give no Segmentation"),
    Counter("pair:skip_unknown_sensor", REJECT, "a frame of a sensor the pairer does not serve"),
    Counter("pair:skip_duplicate", DROP, "a frame with the stamp of the one before"),
    Counter("pair:skip_out_of_order", DROP, "a frame older than the sensor's last"),
    Counter("pair:skip_superseded", DROP, "a waiting frame replaced by a newer one of its sensor"),
    Counter("pair:clock_jump", INFO, "a sensor's clock went back: accepted"),
    Counter("pair:overdue_{sensor}", INFO, "a batch sent without this sensor: its frame was late"),
    Counter("pair:batches", INFO),
    Counter("pair:paired", INFO, "batches with a frame of every sensor"),
    Counter("pair:partial_{reason}", INFO, "batches sent with fewer sensors, by why"),
    Counter("pair:missing_{sensor}", INFO, "batches without this sensor"),
)
