"""gmds_jax: analysis of two-dimensional non-rigid shapes in JAX.

Bronstein, Bronstein, Bruckstein & Kimmel, "Analysis of Two-Dimensional Non-Rigid Shapes",
IJCV 2008: inner geodesics, generalized MDS, Gromov-Hausdorff and partial similarity.
"""

from . import datasets, losses, metrics
from ._cache import configure_compilation_cache
from ._memory import release_freed_arrays
from .distances import (
    ConvergenceWarning,
    GHResult,
    ParetoResult,
    canonical_form,
    canonical_forms_distance,
    evaluate_pair,
    gh_lower_bound,
    gromov_hausdorff,
    partial_similarity,
    smooth_distance,
    solve_pair,
    solve_partial,
)
from .geometry import (
    DEFAULT_METHOD,
    METHODS,
    Shape,
    farthest_point_sampling,
    geodesic_matrix,
    voronoi_areas,
    voronoi_cells,
)
from .geometry.deform import Deformable
from .pairwise import pairwise_distances
from .preprocess import binarize, load_shape, read_image, shape_from_mesh
from .problems import Sampled, pad_sampled, sampled, stack
from .refine import refine_matrix
from .solvers.gh import GMDSOptions
from .solvers.partial import PartialOptions
from .store import PreparedShapes

__version__ = "0.2.0"

#: the folder of JAX's persistent compilation cache (``gmds_jax._cache``), or None when off.
COMPILATION_CACHE = configure_compilation_cache()
release_freed_arrays()  # large freed arrays leave the process (``gmds_jax._memory``)

__all__ = [
    "Shape",
    "load_shape",
    "shape_from_mesh",
    "read_image",
    "binarize",
    "geodesic_matrix",
    "METHODS",
    "DEFAULT_METHOD",
    "farthest_point_sampling",
    "voronoi_areas",
    "voronoi_cells",
    "Sampled",
    "sampled",
    "PreparedShapes",
    "pad_sampled",
    "stack",
    "GMDSOptions",
    "solve_pair",
    "solve_partial",
    "evaluate_pair",
    "ConvergenceWarning",
    "Deformable",
    "GHResult",
    "gromov_hausdorff",
    "gh_lower_bound",
    "canonical_forms_distance",
    "canonical_form",
    "smooth_distance",
    "PartialOptions",
    "ParetoResult",
    "partial_similarity",
    "pairwise_distances",
    "refine_matrix",
    "datasets",
    "losses",
    "metrics",
]
