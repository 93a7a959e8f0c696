"""The operator's live picture: a web page of the network, its aircraft and its alerts.

:mod:`ground.web.scene` (the geometry, drawn once) and :mod:`ground.web.frame` (what moves,
one document per push) are pure; :mod:`ground.web.picture` builds both from a running
:class:`~ground.station.GroundStation`; :mod:`ground.web.recording` writes them into a demo's
run folder and reads them back for ``skylane replay``; :mod:`ground.web.server_io` serves
the page (``static/``: hand-written HTML, CSS and canvas 2-D JavaScript, nothing fetched
from elsewhere) and pushes one frame per period over server-sent events;
:mod:`ground.web.address` parses ``--web [HOST:]PORT``.
"""
