"""motionbase.vision: silhouettes from the world (mask files, videos, background subtraction)."""
from motionbase.vision.masks import (
    GIF_THRESHOLD,
    IMAGE_EXTENSIONS,
    JPEG_THRESHOLD,
    LOSSLESS_THRESHOLD,
    MaskCleaner,
    clean_mask,
    largest_component,
    list_weizmann_sequences,
    load_gif_masks,
    load_mask_folder,
    load_weizmann_masks,
    natural_sort_key,
    save_mask_folder,
)
from motionbase.vision.edges import (
    BodyRaster,
    EdgeMap,
    chamfer,
    chamfer_of_samples,
    edge_map,
    occluding_edges,
    occluding_samples,
    raster_bodies,
    shaded_frames,
)
from motionbase.vision.video import (
    BACKGROUND_METHODS,
    DECODE_TIMEOUT_S,
    Video,
    VideoDecodeError,
    masks_from_frames,
    masks_from_video,
    read_video,
)

__all__ = [
    "BodyRaster",
    "EdgeMap",
    "chamfer",
    "chamfer_of_samples",
    "edge_map",
    "occluding_edges",
    "occluding_samples",
    "raster_bodies",
    "shaded_frames",
    "GIF_THRESHOLD",
    "IMAGE_EXTENSIONS",
    "JPEG_THRESHOLD",
    "LOSSLESS_THRESHOLD",
    "MaskCleaner",
    "clean_mask",
    "largest_component",
    "list_weizmann_sequences",
    "load_gif_masks",
    "load_mask_folder",
    "load_weizmann_masks",
    "natural_sort_key",
    "save_mask_folder",
    "BACKGROUND_METHODS",
    "DECODE_TIMEOUT_S",
    "Video",
    "VideoDecodeError",
    "masks_from_frames",
    "masks_from_video",
    "read_video",
]

from motionbase.vision.contour import (  # noqa: E402
    ContourBatch,
    EmptySilhouetteError,
    mask_contour_points,
    mask_contour_points_batch,
)

__all__ += ["ContourBatch", "EmptySilhouetteError", "mask_contour_points", "mask_contour_points_batch"]
