"""The vehicle simulator's Health counters and their kinds (forksense/contracts/counters.py)."""

from forksense.contracts.counters import DROP, INFO, REJECT, Counter, CounterTable

COUNTERS = CounterTable(
    Counter("can_rx_unknown_id", REJECT, "a received frame id outside the receive allowlist"),
    Counter("can_rx_{e2e_status}", REJECT, "a received frame the E2E check refuses (crc, counter, length)"),
    Counter("can_rx_out_of_range", REJECT, "a received frame with a signal outside its DBC range"),
    Counter("can_rx_error", DROP, "a CAN receive error (the bus thread goes on)"),
    Counter("safe_state_entered", INFO, "times the controller went to its safe state (command link lost)"),
    Counter("link_restored", INFO, "times the command link came back"),
)
