"""The wire protocol shared with robot firmware (MAVLink dialect, generated bindings)."""
