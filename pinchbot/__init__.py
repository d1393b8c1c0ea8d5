"""PinchBot."""
