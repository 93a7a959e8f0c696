"""Trust and wire: canonical JSON, signatures and keys, MAVLink signing, the vehicle-state format,
Zenoh key expressions, the bad-link fault model (pure)."""
