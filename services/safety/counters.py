"""The safety service's Health counters and their kinds (forksense/contracts/counters.py)."""

from forksense.contracts.counters import DROP, INFO, REJECT, Counter, CounterTable

CAN_RX = CounterTable(
    Counter("can_rx_unknown_id", REJECT, "a received frame id outside the receive allowlist"),
    Counter("can_rx_{e2e_status}", REJECT, "a received frame the E2E check refuses (crc, counter, length)"),
    Counter("can_rx_out_of_range", REJECT, "a received frame with a signal outside its DBC range"),
    Counter("can_rx_error", DROP, "a CAN receive error (the bus thread goes on)"),
)

COUNTERS = CAN_RX + CounterTable(
    Counter("can_tx_encode_error", DROP, "a command that could not be encoded: not sent"),
    Counter("can_tx_send_error", DROP, "a command the bus refused to send"),
    Counter("bad_segmentation:{sensor}", REJECT, "a Segmentation that does not fit its frame: none"),
    Counter("bad_frame:{sensor}", REJECT, "a Frame the geometric guard cannot use (payload or shape)"),
    Counter(
        "operator_reset_rx_{refusal}",
        REJECT,
        "an OperatorReset frame refused: its E2E status (initial and sync are a press's first frames), "
        "or out_of_range (a Request neither NONE nor RESET: a stuck or flipped bit)",
    ),
    Counter("operator_reset", INFO, "an operator's reset press (OperatorReset): one request to the policy"),
    Counter("operator_reset_expired", DROP, "a reset request no decision took within E2ETimeoutMs: dropped"),
    Counter("deadline_miss", DROP, "a 20 ms cycle without a fresh decision: STOP + DEADLINE_MISS sent"),
)
