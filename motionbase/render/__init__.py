"""Rendering: cameras, the convolution-curve silhouette renderer and model contour points."""
from motionbase.render.camera import (
    CameraPose,
    ImageCamera,
    PinholeCamera,
    WeakPerspectiveCamera,
    look_at,
    pinhole_intrinsics,
    project_pinhole,
    project_weak_perspective,
    side_camera,
    upright_camera,
    upright_rotation,
    world_to_camera,
)
from motionbase.render.contour import (
    ContourPoints,
    ContourSettings,
    ModelContour,
    OutlineSamples,
    model_contour_points,
    union_outline_samples,
)
from motionbase.render.silhouette import (
    ConvolutionKernel,
    FieldWithGrad,
    SilhouetteLoss,
    SilhouetteRender,
    SilhouetteSettings,
    SoftSilhouetteRenderer,
    convolution_kernel,
    render_silhouette,
    segment_field,
    soft_iou_loss,
)

__all__ = [
    "CameraPose", "ImageCamera", "PinholeCamera", "WeakPerspectiveCamera", "look_at", "pinhole_intrinsics", "project_pinhole",
    "project_weak_perspective", "side_camera", "upright_camera", "upright_rotation", "world_to_camera",
    "ContourPoints", "ContourSettings", "ModelContour", "OutlineSamples", "model_contour_points",
    "union_outline_samples", "ConvolutionKernel", "FieldWithGrad", "SilhouetteLoss", "SilhouetteRender",
    "SilhouetteSettings", "SoftSilhouetteRenderer", "convolution_kernel", "render_silhouette", "segment_field",
    "soft_iou_loss",
]
