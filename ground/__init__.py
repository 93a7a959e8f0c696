"""Ground infrastructure: broadcaster, admission and monitor (issue 5 items 1-4).

Pure logic, clock injected, no transport: :mod:`ground.network` (network, link and routes
files), :mod:`ground.broadcaster` (current protocol versions, the bytes to publish),
:mod:`ground.admission` (entry slots, Prop. 3), :mod:`ground.monitor` with
:mod:`ground.malfunction` and :mod:`ground.alerts` (live metrics and alerts),
:mod:`ground.station` (all of them behind one lock, bytes in and out) and :mod:`ground.view`
(the rich terminal view). Zenoh lives only in :mod:`ground.zenoh_io`.

What goes over Zenoh (``<net>`` is the network name; all payloads JSON, UTF-8):

========================================  =====================================================
``skylane/<net>/link/<id>/protocol``      put + queryable: the ``skylane.link/1`` document
                                          (canonical: sorted keys, compact)
``skylane/<net>/route/<vehicle>``         put + queryable: ``{"schema": "skylane.route/1",
                                          "network", "vehicle", "version", "links": [...]}``
``skylane/<net>/vehicle/*/state``         subscribed: ``skylane.state/1`` (docs/wire.md)
``skylane/<net>/admission/<link>``        queryable. Request: ``{"vehicle": id, "group":
                                          [ids] (optional), "q_m": [[x,y,z],...] and "p_mps":
                                          [[...]] (optional, predicted entry states in the link
                                          frame, one row per group member; default: their
                                          last published states), "earliest_unix_s"
                                          (optional)}``. Reply: ``{"schema":
                                          "skylane.admission/1", "granted": bool,
                                          "slot_unix_s": t or null, "reason": str, "link",
                                          "vehicles", "kappa", "gamma", "entry_energy",
                                          "predicted_h", "c_star"}``
``skylane/<net>/alert/<kind>/<vehicle>``  put: ``{"schema": "skylane.alert/1", "network",
                                          "kind", "vehicle", "link", "t_unix_s", "reason",
                                          "value", "limit", "other"}``; kinds separation,
                                          speed, boundary, rogue, malfunction, stale
``skylane/<net>/ground/swap/<link>``      queryable (operator): payload a link document;
                                          reply ``{"ok": true, "link", "version"}`` or
                                          ``{"ok": false, "link", "problems": [...]}``
``skylane/<net>/ground/route/<vehicle>``  queryable (operator): payload ``{"links": [...]}``;
                                          reply ``{"ok", "vehicle", "links" | "problems"}``
========================================  =====================================================
"""
