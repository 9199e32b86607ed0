"""Building blocks of sort-first parallel volume rendering (thesis ch. 6):
frustum culling of bricks (:mod:`.frustum`), pixel-cost load balancing with
the two-level partition (:mod:`.partition`) and brick caching with LRU or
proximity eviction (:mod:`.cache`), and the renderer that drives them over MPI
(:mod:`.render`, :class:`SortFirst`); the sort-last baseline it is compared
with (:mod:`.sortlast`, :class:`SortLast`: a static k-d distribution of the
bricks, direct-send or binary-swap compositing). Nothing here imports
mpi4py: the distributed split takes the communicator it is given."""

from .cache import BrickCache, FrameStats, frames_above, recorded_path
from .frustum import (
    Cone,
    boxes_in_frustum,
    camera_rays,
    cone,
    cone_distance,
    ray_box_lengths,
    region_planes,
    swept,
)
from .partition import (
    imbalance,
    imbalance_summary,
    layout,
    performance_split,
    pixel_cost,
    scale_regions,
    split,
    split_distributed,
    summed_area,
)
from .render import FrameReport, SortFirst, SortFirstError, launched_ranks, world_comm
from .sortlast import SortLast, SortLastError, SortLastReport

__all__ = [
    "BrickCache", "Cone", "FrameReport", "FrameStats", "SortFirst", "SortFirstError",
    "boxes_in_frustum", "camera_rays", "cone",
    "cone_distance", "frames_above", "imbalance", "imbalance_summary", "layout",
    "performance_split", "pixel_cost", "ray_box_lengths", "recorded_path", "region_planes",
    "scale_regions", "split", "split_distributed", "summed_area", "swept", "launched_ranks",
    "world_comm", "SortLast", "SortLastError", "SortLastReport",
]
