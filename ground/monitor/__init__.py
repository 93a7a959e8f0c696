"""The ground monitor (issue 5 item 3, one pass per tick since issue 16 item 4).

:mod:`~ground.monitor.core` (the :class:`Monitor`: ingest, tick, queries),
:mod:`~ground.monitor.rows` (the vehicles' last states as rows of arrays),
:mod:`~ground.monitor.tracks` (every vehicle's malfunction track at once),
:mod:`~ground.monitor.alerting` (checks' masks to alerts) and :mod:`~ground.monitor.types`
(configuration, metrics and views).
"""

from .core import Monitor
from .types import LinkMetrics, MonitorConfig, Snapshot, VehicleView

__all__ = ["LinkMetrics", "Monitor", "MonitorConfig", "Snapshot", "VehicleView"]
