"""The ground's journal: an append-only record of what the ground decided and published.

``events`` (the pure event model and its filter), ``recovery`` (what a restarted ground
takes back), ``export`` (JSON Lines and CSV), ``sqlite_io`` (the SQLite file and its lock).
"""
