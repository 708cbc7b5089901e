"""motionbase.match: shape contexts and the shape-context matching cost (paper eq. 3).

The descriptor function itself is ``motionbase.match.shape_context.shape_context``: it is not
re-exported here, so that ``motionbase.match.shape_context`` stays the submodule (re-exporting a
function of the same name would shadow it and break ``import motionbase.match.shape_context as m``
and ``mock.patch`` paths). Everything else is available from this package.
"""
from motionbase.match import shape_context  # noqa: F401  (the submodule)
from motionbase.match.shape_context import (
    CHI2_MAX,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_N_ANGULAR,
    DEFAULT_N_RADIAL,
    DEFAULT_R_INNER,
    DEFAULT_R_OUTER,
    ShapeContext,
    ShapeContextCost,
    ShapeContextLoss,
    chi2_cost_matrix,
    matching_cost,
    radial_bin_edges,
    shape_context_cost,
    shape_context_loss,
    soft_shape_context,
)

__all__ = [
    "CHI2_MAX",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_N_ANGULAR",
    "DEFAULT_N_RADIAL",
    "DEFAULT_R_INNER",
    "DEFAULT_R_OUTER",
    "ShapeContext",
    "ShapeContextCost",
    "ShapeContextLoss",
    "chi2_cost_matrix",
    "matching_cost",
    "radial_bin_edges",
    "shape_context_cost",
    "shape_context_loss",
    "soft_shape_context",
]
