"""Autopilot emulation: the base state machine, its typed requests, each firmware family
(ArduPlane, ArduCopter, PX4), their wire flavours and parameter tables."""
