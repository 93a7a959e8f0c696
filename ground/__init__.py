"""Ground infrastructure: broadcaster, admission and monitor."""
