"""CAN buses opened from config (socketcan, virtual, or the Zenoh CAN bus) and the frame log."""
