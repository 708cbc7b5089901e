"""Occluding edges inside the silhouette (motionbase.vision.edges) against naive references."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.render.camera import ImageCamera
from motionbase.vision import edges as E
from motionbase.vision.synthetic import DEFAULT_FOCAL, part_albedo, render_sequence

# two capsules crossing: a near one (z = 4.9 m) from top left to bottom right, a far one (z = 5.1 m)
# from top right to bottom left; a third, short one at the near one's depth where they cross
START = torch.tensor([0, 2, 4])
END = torch.tensor([1, 3, 5])
RADIUS = torch.tensor([0.06, 0.06, 0.05], dtype=torch.float64)


def _crossing(near_z: float = 4.9, far_z: float = 5.1) -> torch.Tensor:
    return torch.tensor([[[-0.3, -0.4, near_z], [0.3, 0.4, near_z], [0.3, -0.4, far_z], [-0.3, 0.4, far_z],
                          [0.6, 0.6, near_z], [0.7, 0.7, near_z]]], dtype=torch.float64)


CAMERAS = [ImageCamera((120, 140), 200.0, "synthetic"),
           ImageCamera((120, 140), 200.0, "synthetic", perspective=False, depth=5.0)]


def _naive_raster(joints, camera):
    """A pixel-by-pixel loop in numpy: every capsule's front surface at every pixel, the nearest kept."""
    H, W = camera.image_size
    f, (cx, cy) = camera.focal, camera.principal_point
    J = joints.numpy()
    label = -np.ones((H, W), int)
    depth = np.full((H, W), np.inf)
    for s in range(len(START)):
        pa, pb, rho = J[START[s]], J[END[s]], float(RADIUS[s])
        za = pa[2] if camera.perspective else camera.depth
        zb = pb[2] if camera.perspective else camera.depth
        a = np.array([f * pa[0] / za + cx, f * pa[1] / za + cy])
        b = np.array([f * pb[0] / zb + cx, f * pb[1] / zb + cy])
        k = f / (0.5 * (pa[2] + pb[2]) if camera.perspective else camera.depth)
        for y in range(H):
            for x in range(W):
                p = np.array([x, y], float)
                d = b - a
                t = min(max(np.dot(p - a, d) / max(np.dot(d, d), 1e-12), 0.0), 1.0)
                dist = np.linalg.norm(p - a - t * d)
                if dist < rho * k:
                    z = pa[2] + t * (pb[2] - pa[2]) - math.sqrt(max(rho * rho - (dist / k) ** 2, 0.0))
                    if z < depth[y, x]:
                        depth[y, x], label[y, x] = z, s
    return label, depth


@pytest.mark.parametrize("camera", CAMERAS, ids=["pinhole", "weak"])
def test_raster_equals_a_pixel_loop(camera):
    r = E.raster_bodies(_crossing(), START, END, RADIUS, camera)
    label, depth = _naive_raster(_crossing()[0], camera)
    np.testing.assert_array_equal(r.label[0].numpy(), label)
    inside = label >= 0
    np.testing.assert_allclose(r.depth[0].numpy()[inside], depth[inside], atol=1e-9)
    assert np.isinf(r.depth[0].numpy()[~inside]).all() and (r.facing[0].numpy()[~inside] == 0).all()
    assert 0 < r.facing[0][torch.from_numpy(inside)].max() <= 1


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("camera", CAMERAS, ids=["pinhole", "weak"])
def test_compiled_raster_equals_the_torch_path(camera, dtype):
    """The compiled z-buffer against the torch path on a batch of bodies (the crossing, its depth
    mirror, one moved half out of the image, one wholly outside): the same labels; depths and
    facings within an ulp (torch's vectorised square root is not always correctly rounded)."""
    j = _crossing()
    bodies = torch.cat([j, E.depth_mirror_joints(j), j + torch.tensor([0.9, 0.0, 0.0], dtype=torch.float64),
                        j + torch.tensor([9.0, 0.0, 0.0], dtype=torch.float64)]).to(dtype)
    ref = E.raster_bodies(bodies, START, END, RADIUS, camera, backend="torch")
    got = E.raster_bodies(bodies, START, END, RADIUS, camera, backend="compiled")
    auto = E.raster_bodies(bodies, START, END, RADIUS, camera)
    assert torch.equal(got.label, ref.label) and torch.equal(auto.label, got.label) and (ref.label[3] == -1).all()
    assert got.depth.dtype == got.facing.dtype == dtype and got.label.dtype == torch.long
    inside = ref.label >= 0
    assert torch.isinf(got.depth[~inside]).all() and (got.facing[~inside] == 0).all()
    eps = torch.finfo(dtype).eps
    torch.testing.assert_close(got.depth[inside], ref.depth[inside], rtol=4 * eps, atol=0)
    torch.testing.assert_close(got.facing[inside], ref.facing[inside], rtol=0, atol=64 * eps)
    # what the depth order reads from them, the same
    assert torch.equal(E.occluding_edges(got), E.occluding_edges(ref))
    # with autograd the torch path runs
    grad = bodies.clone().requires_grad_(True)
    assert torch.equal(E.raster_bodies(grad, START, END, RADIUS, camera).label, ref.label)


def test_raster_backend_is_checked():
    with pytest.raises(ConfigError, match="backend must be 'auto', 'torch' or 'compiled', got 'gpu'"):
        E.raster_bodies(_crossing(), START, END, RADIUS, CAMERAS[0], backend="gpu")


def test_compiled_raster_of_bodies_that_do_not_project_is_the_torch_paths():
    """A NaN joint: the torch path's error, not a box from a NaN cast; a body far outside: nothing drawn."""
    bad = _crossing().clone()
    bad[0, 0, 0] = math.nan
    for backend in ("torch", "compiled"):
        with pytest.raises(ValueError, match="cannot convert float NaN to integer"):
            E.raster_bodies(bad, START, END, RADIUS, CAMERAS[0], backend=backend)
    far = _crossing() + torch.tensor([1e30, 0.0, 0.0], dtype=torch.float64)
    r = E.raster_bodies(far, START, END, RADIUS, CAMERAS[0], backend="compiled")
    assert (r.label == -1).all() and torch.isinf(r.depth).all()


def test_occluding_edges_are_the_near_limbs_outline_where_it_crosses():
    cam = CAMERAS[0]
    r = E.raster_bodies(_crossing(), START, END, RADIUS, cam)
    occ = E.occluding_edges(r)[0]
    lab = r.label[0]
    # every occluding pixel is on the near capsule (0, or the short one at its depth: 2), beside the far one
    assert occ.any() and set(lab[occ].tolist()) == {0}
    # the mirror (depth reversed) puts the far capsule in front: its outline there instead
    r_m = E.raster_bodies(E.depth_mirror_joints(_crossing()), START, END, RADIUS, cam)
    occ_m = E.occluding_edges(r_m)[0]
    assert occ_m.any() and set(r_m.label[0][occ_m].tolist()) == {1}
    # depth steps below min_gap are no edge: both capsules at one depth
    flat = E.raster_bodies(_crossing(5.0, 5.0), START, END, RADIUS, cam)
    assert not E.occluding_edges(flat).any()
    with pytest.raises(ConfigError, match="min_gap must be positive"):
        E.occluding_edges(r, 0.0)


def test_depth_mirror_joints_reflects_across_the_line_of_sight():
    j = torch.tensor([[[0.1, 0.2, 5.0], [0.3, -0.1, 5.2], [-0.2, 0.4, 4.7]]], dtype=torch.float64)
    # weak perspective: through the plane of the root's depth
    m = E.depth_mirror_joints(j, along_sight=False)
    np.testing.assert_allclose(m[..., :2].numpy(), j[..., :2].numpy())
    np.testing.assert_allclose(m[..., 2].numpy(), [[5.0, 4.8, 5.3]])
    np.testing.assert_allclose(E.depth_mirror_joints(m, along_sight=False).numpy(), j.numpy())
    # pinhole: across the line of sight to the root, n = (X, 0, Z)/|.|
    m = E.depth_mirror_joints(j)
    n = np.array([0.1, 0.0, 5.0]) / np.hypot(0.1, 5.0)
    for k in range(3):
        p, r = j[0, k].numpy(), j[0, 0].numpy()
        np.testing.assert_allclose(m[0, k].numpy(), p - 2 * np.dot(p - r, n) * n, atol=1e-12)
    np.testing.assert_allclose(E.depth_mirror_joints(m).numpy(), j.numpy(), atol=1e-12)  # an involution
    # a point beside the root square to the line of sight stays: the silhouette's other reading
    side = j.clone()
    side[0, 1] = j[0, 0] + torch.tensor([5.0, 0.3, -0.1], dtype=torch.float64) * 0.02
    np.testing.assert_allclose(E.depth_mirror_joints(side)[0, 1].numpy(), side[0, 1].numpy(), atol=1e-12)


def test_edge_map_reads_canny_inside_the_eroded_mask_and_its_distance():
    import cv2

    img = np.full((60, 80), 40, np.uint8)
    img[10:50, 20:60] = 200
    img[10:50, 38:42] = 60            # an inner stripe: edges inside the body
    mask = np.zeros((60, 80), bool)
    mask[10:50, 20:60] = True
    em = E.edge_map(img, mask)
    canny = cv2.Canny(img, 40, 100) > 0
    inner = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    np.testing.assert_array_equal(em.edges.numpy(), canny & inner)
    assert em.n_edges == int((canny & inner).sum()) > 0
    # the distance transform: brute force over the edge pixels
    ys, xs = np.nonzero(em.edges.numpy())
    for y, x in [(30, 25), (12, 70), (45, 39)]:
        want = np.sqrt((ys - y) ** 2 + (xs - x) ** 2).min()
        assert float(em.distance[y, x]) == pytest.approx(want, abs=0.05)
    # the outline alone is no edge; an RGB frame reads as its grey
    plain = np.full((60, 80), 40, np.uint8)
    plain[mask] = 200
    assert E.edge_map(plain, mask).n_edges == 0 and torch.isinf(E.edge_map(plain, mask).distance).all()
    rgb = np.repeat(img[..., None], 3, -1)
    assert torch.equal(E.edge_map(rgb, mask).edges, em.edges)
    # colour frames are RGB (read_video's): red reads darker than blue would as BGR
    col = np.zeros((60, 80, 3), np.uint8)
    col[10:50, 20:60] = (200, 30, 30)
    want = cv2.Canny(cv2.cvtColor(col, cv2.COLOR_RGB2GRAY), 40, 100) > 0
    np.testing.assert_array_equal(E.edge_map(col, mask, erode=0).edges.numpy(), want & mask)
    with pytest.raises(ShapeError, match=r"\(H, W\) grey or \(H, W, 3\) RGB"):
        E.edge_map(np.zeros((60, 80, 4), np.uint8), mask)
    with pytest.raises(ShapeError, match="the frame is"):
        E.edge_map(img[:50], mask)
    with pytest.raises(ConfigError, match="erode"):
        E.edge_map(img, mask, erode=-1)


def test_chamfer_is_the_truncated_mean_distance():
    edges = torch.zeros(20, 20, dtype=torch.bool)
    edges[10, 2:18] = True
    em = E.EdgeMap(edges, torch.tensor(np.abs(np.arange(20)[:, None] - 10).repeat(20, 1), dtype=torch.float32), 16)
    body = torch.zeros(20, 20, dtype=torch.bool)
    body[12, 0:10] = True             # 2 px away
    body[19, 0:10] = True             # 9 px away: truncated at 6
    assert E.chamfer(body, em, min_pixels=8) == pytest.approx((10 * 2 + 10 * 6) / 20)
    assert math.isnan(E.chamfer(body, em)) and E.MIN_OCCLUDING_PIXELS > 20  # too few to tell
    assert math.isnan(E.chamfer(body & False, em, min_pixels=8))
    with pytest.raises(ShapeError, match="occluding edges"):
        E.chamfer(body[:10], em)


@pytest.mark.parametrize("camera", CAMERAS, ids=["pinhole", "weak"])
def test_occluding_samples_compiled_equals_torch_and_a_loop(camera, heldout_walk, walk_model):
    g = walk_model.geometry
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:12], math.pi / 2, 25,
                          focal=DEFAULT_FOCAL if camera.perspective else None)
    J = seq.joints_camera + (0 if camera.perspective else torch.tensor([0.0, 0.95, 5.0], dtype=torch.float64))
    cam = seq.camera
    for dt in (torch.float64, torch.float32):
        pts_t, e_t = E.occluding_samples(J.to(dt), g.start, g.end, g.radius.to(dt), cam, backend="torch")
        pts_c, e_c = E.occluding_samples(J.to(dt), g.start, g.end, g.radius.to(dt), cam, backend="compiled")
        assert torch.equal(pts_t, pts_c) and torch.equal(e_t, e_c) and e_t.any()
    # a loop over one body's points: inside another capsule, and nearer than every capsule that holds it
    pts, e = E.occluding_samples(J[:1], g.start, g.end, g.radius, cam, backend="torch")
    r = E.raster_bodies(J[:1], g.start, g.end, g.radius, cam)
    pa, pb = J[0, g.start], J[0, g.end]
    S, k = len(g.start), E.DEFAULT_SIDE_SAMPLES
    for n in range(pts.shape[1]):
        s, p = n // (2 * k), pts[0, n]
        u = (n % k + 0.5) / k
        z_rim = float(pa[s, 2] + u * (pb[s, 2] - pa[s, 2]))
        covers = []
        for j in range(S):
            if j == s:
                continue
            a = E._project(pa[j], cam)
            b = E._project(pb[j], cam)
            k_px = cam.focal / (float(0.5 * (pa[j, 2] + pb[j, 2])) if cam.perspective else cam.depth)
            d = b - a
            t = float(((p - a) @ d) / max(float(d @ d), 1e-12))
            t = min(max(t, 0.0), 1.0)
            dist = float((p - a - t * d).norm())
            if dist < float(g.radius[j]) * k_px:
                dm = dist / k_px
                covers.append(float(pa[j, 2] + t * (pb[j, 2] - pa[j, 2])) - math.sqrt(max(float(g.radius[j]) ** 2 - dm * dm, 0)))
        want = bool(covers) and all(z_rim + E.DEFAULT_MIN_GAP <= c for c in covers)
        assert bool(e[0, n]) == want, n
    assert r.label.shape == (1,) + tuple(cam.image_size)


def test_occluding_samples_bad_input():
    cam = CAMERAS[0]
    with pytest.raises(ShapeError, match=r"joints must have shape \(N, J, 3\)"):
        E.occluding_samples(_crossing()[0], START, END, RADIUS, cam)
    with pytest.raises(ConfigError, match="samples must be at least 1"):
        E.occluding_samples(_crossing(), START, END, RADIUS, cam, samples=0)
    with pytest.raises(ConfigError, match="backend must be"):
        E.occluding_samples(_crossing(), START, END, RADIUS, cam, backend="gpu")
    with pytest.raises(ShapeError, match=r"joints must have shape \(B, J, 3\)"):
        E.raster_bodies(_crossing()[0], START, END, RADIUS, cam)
    with pytest.raises(ShapeError, match="start, end must be"):
        E.raster_bodies(_crossing(), START, END[:2], RADIUS, cam)
    with pytest.raises(ShapeError, match="radius"):
        E.occluding_samples(_crossing(), START, END, RADIUS[:2], cam)
    with pytest.raises(ConfigError, match="scale must be positive"):
        E.depth_order_evidence(_crossing()[0], (START, END, RADIUS), cam, E.edge_map(np.zeros((120, 140), np.uint8),
                                                                                  np.ones((120, 140), bool)), scale=0)


def test_shaded_render_tells_the_truth_from_its_depth_mirror(heldout_walk, walk_model):
    """On a shaded render of a side-view walk the truth's occluding outlines lie nearer the frames'
    edges than its depth mirror's on most frames (the cue the tracker weighs)."""
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:30], math.pi / 2, 25, shaded=True)
    assert seq.frames.shape == seq.masks.shape and seq.frames.dtype == torch.uint8
    # the frames show the body where the masks do (hard capsules against the soft render's threshold)
    body = seq.frames != 128
    iou = float((body & seq.masks).sum() / (body | seq.masks).sum())
    assert iou > 0.7
    g = walk_model.geometry
    J = seq.joints_camera + torch.tensor([0.0, 0.95, 5.0], dtype=torch.float64)
    margins = []
    for t in range(30):
        em = E.edge_map(seq.frames[t], seq.masks[t])
        both = torch.stack([J[t], E.depth_mirror_joints(J[t])])
        d = E.chamfer_of_samples(*E.occluding_samples(both, g.start, g.end, g.radius, seq.camera), em)
        ev = E.depth_order_evidence(J[t], (g.start, g.end, g.radius), seq.camera, em)
        margins.append((float(d[1] - d[0]), ev.mirror - ev.body))
    m = np.array(margins)
    assert (m[:, 0] > 0).mean() > 0.75 and (m[:, 1] > 0).mean() > 0.75
    assert render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:2], 0.0, 25).frames is None


def test_part_albedo_and_shaded_frames():
    alb = part_albedo(["lfemur", "head", "thorax", "rtoes"])
    np.testing.assert_allclose(alb.numpy(), [0.30, 0.85, 0.65, 0.25])
    r = E.raster_bodies(_crossing(), START, END, RADIUS, CAMERAS[0])
    img = E.shaded_frames(r, torch.tensor([0.2, 0.9, 0.5]))
    lab = r.label[0]
    assert (img[0][lab < 0] == 128).all()
    # I = albedo (0.35 + 0.65 cos): brightest on the axis
    on = img[0][lab == 1].max()
    assert int(on) == round(255 * 0.9 * (0.35 + 0.65 * float(r.facing[0][lab == 1].max())))
    with pytest.raises(ShapeError, match="albedo has 2 segments"):
        E.shaded_frames(r, torch.tensor([0.2, 0.9]))
