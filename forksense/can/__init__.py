"""The CAN protocol of forksense: the DBC codec, E2E protection and the allowlists. No bus, no I/O."""
