"""numba for the compiled CPU kernels, where it can be imported.

numba is a declared dependency; where it cannot be imported the kernels' modules keep their torch
paths (``AVAILABLE`` False, ``numba`` None). One import shared by
:mod:`motionbase.body._fk_cpu`, :mod:`motionbase.render._silhouette_cpu`,
:mod:`motionbase.render._contour_cpu`, :mod:`motionbase.match._chi2_cpu` and
:mod:`motionbase.vision._edges_cpu` (:mod:`motionbase.match._histogram_cpu` imports numba's
extension API and llvmlite besides, in its own guard).
"""
from __future__ import annotations

try:
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False

__all__ = ["AVAILABLE", "numba"]
