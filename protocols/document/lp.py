"""The linear programmes of the geometry (scipy's HiGHS ``linprog``), imported on first use.

``import scipy.optimize`` costs about 0.7 s of CPU here, and every ``skylane`` command imports
``protocols`` (``skylane router``, ``skylane --help`` and the SITL never solve one), so the
modules that do (geometry, link_table, the wire's cells, the simulator's set sampling) call
this one instead of importing scipy.optimize at module level.
"""

from __future__ import annotations

from typing import Any


def linprog(*args: Any, **kwargs: Any) -> Any:
    """``scipy.optimize.linprog(*args, **kwargs)``; scipy.optimize is imported at the first call."""
    from scipy.optimize import linprog as _linprog

    return _linprog(*args, **kwargs)
