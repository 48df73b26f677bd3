from .geodesics import DEFAULT_METHOD, METHODS, geodesic_matrix
from .mesh import Shape
from .sampling import farthest_point_sampling, voronoi_areas, voronoi_cells

__all__ = [
    "Shape",
    "geodesic_matrix",
    "METHODS",
    "DEFAULT_METHOD",
    "farthest_point_sampling",
    "voronoi_areas",
    "voronoi_cells",
]
