"""The demo's web map: the ground's page served from the process that holds the station
(the ground child, or ``--fast``'s one process), its URL left in ``RUN_DIR/web-url``."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

URL_FILE = "web-url"


@contextlib.contextmanager
def web_for_demo(picture: Any, web: str | None, run_dir: Path) -> Iterator[str | None]:
    """Serve ``picture`` on ``web`` (``[HOST:]PORT``; nothing if None) for the block; the
    token, if any, comes from ``$SKYLANE_WEB_TOKEN`` (not the command line: ``ps`` shows it).
    """
    if web is None:
        yield None
        return
    from ground.web.address import parse_web_address
    from ground.web.server_io import WebServer

    token = os.environ.get("SKYLANE_WEB_TOKEN") or None
    with WebServer(picture, parse_web_address(web), token=token) as server:
        url = server.url + (f"?token={token}" if token else "")
        (run_dir / URL_FILE).write_text(url)
        yield url
