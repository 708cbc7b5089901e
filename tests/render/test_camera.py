"""Tests of motionbase.render.camera against naive numpy projections written here."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.render.camera import (
    DEFAULT_VERTICAL_FOV,
    CameraPose,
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

F64 = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def random_camera(n: int | None = None, seed: int = 0):
    """Random intrinsics and a camera 4-6 m from the origin looking roughly at it (float64)."""
    rng = np.random.default_rng(seed)
    shape = () if n is None else (n,)
    rot = Rotation.from_rotvec(rng.normal(scale=0.3, size=shape + (3,)))
    R = rot.as_matrix()
    t = np.concatenate([rng.normal(scale=0.3, size=shape + (2,)), rng.uniform(4, 6, size=shape + (1,))], -1)
    K = np.zeros(shape + (3, 3))
    K[..., 0, 0] = rng.uniform(300, 600, size=shape)
    K[..., 1, 1] = rng.uniform(300, 600, size=shape)
    K[..., 0, 2] = rng.uniform(100, 200, size=shape)
    K[..., 1, 2] = rng.uniform(80, 150, size=shape)
    K[..., 2, 2] = 1.0
    return K, R, t


def naive_pinhole(X, K, R, t):
    """Per-point numpy pinhole: x = K (R X + t), u = x[:2] / x[2]."""
    out = np.zeros(X.shape[:-1] + (2,))
    for j in range(X.shape[0]):
        xc = R @ X[j] + t
        h = K @ xc
        out[j] = h[:2] / h[2]
    return out


def body_points(J: int = 15, seed: int = 1) -> torch.Tensor:
    """Points in a 2 m tall box around the world's vertical axis (CMU, Y up)."""
    g = _gen(seed)
    x = torch.rand(J, 3, generator=g, dtype=F64)
    return x * torch.tensor([0.8, 1.8, 0.6], dtype=F64) - torch.tensor([0.4, 0.0, 0.3], dtype=F64)


def ry(theta: float) -> torch.Tensor:
    c, s = math.cos(theta), math.sin(theta)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=F64)


# ------------------------------------------------------------------------------------------------
# pinhole
# ------------------------------------------------------------------------------------------------


def test_pinhole_matches_naive_numpy():
    K, R, t = random_camera(seed=2)
    X = body_points(20).numpy()
    cam = PinholeCamera(torch.from_numpy(K), torch.from_numpy(R), torch.from_numpy(t))
    got = cam.project(torch.from_numpy(X)).numpy()
    np.testing.assert_allclose(got, naive_pinhole(X, K, R, t), rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.to_camera(torch.from_numpy(X)).numpy(), X @ R.T + t, atol=1e-12)


def test_pinhole_device_dtype(device, dtype):
    K, R, t = random_camera(seed=3)
    cam = PinholeCamera(*(torch.from_numpy(a).to(device, dtype) for a in (K, R, t)))
    X = body_points(7).to(device, dtype)
    uv = cam(X)
    assert uv.shape == (7, 2) and uv.dtype == dtype and uv.device.type == device.type
    np.testing.assert_allclose(uv.cpu().double().numpy(), naive_pinhole(X.cpu().double().numpy(), K, R, t),
                               rtol=1e-5 if dtype == torch.float32 else 1e-10)
    # float32 camera buffers, float64 points: computed in the points' dtype
    cam32 = cam.to(torch.float32)
    assert cam32.K.dtype == torch.float32 and cam32(X.double()).dtype == torch.float64


def test_optical_axis_projects_to_principal_point():
    K, R, t = random_camera(seed=4)
    cam = PinholeCamera(torch.from_numpy(K), torch.from_numpy(R), torch.from_numpy(t))
    centre = cam.pose.center
    axis = cam.R[2]  # camera +z in world coordinates
    pts = centre + torch.tensor([0.5, 2.0, 7.0], dtype=F64)[:, None] * axis
    uv = cam.project(pts)
    torch.testing.assert_close(uv, cam.K[:2, 2].expand(3, 2))
    torch.testing.assert_close(cam.to_camera(centre[None]), torch.zeros(1, 3, dtype=F64), atol=1e-12, rtol=0)


def test_pinhole_batched_equals_loop():
    N, J = 4, 6
    K, R, t = random_camera(N, seed=5)
    Kt, Rt, tt = (torch.from_numpy(a) for a in (K, R, t))
    cam = PinholeCamera(Kt, Rt, tt)
    assert cam.batch_shape == (N,)
    X = torch.stack([body_points(J, seed=10 + n) for n in range(N)])
    # N bodies through N cameras, pairwise
    got = cam.project(X)
    assert got.shape == (N, J, 2)
    for n in range(N):
        np.testing.assert_allclose(got[n].numpy(), naive_pinhole(X[n].numpy(), K[n], R[n], t[n]), atol=1e-9)
    # one body seen by N cameras
    got = cam.project(X[0])
    for n in range(N):
        np.testing.assert_allclose(got[n].numpy(), naive_pinhole(X[0].numpy(), K[n], R[n], t[n]), atol=1e-9)
    # a (B, N) batch of bodies; one shared K with per-camera extrinsics
    Xb = torch.stack([X, X.flip(0)])
    got = PinholeCamera(Kt[0], Rt, tt).project(Xb)
    assert got.shape == (2, N, J, 2)
    for b in range(2):
        for n in range(N):
            np.testing.assert_allclose(got[b, n].numpy(), naive_pinhole(Xb[b, n].numpy(), K[0], R[n], t[n]), atol=1e-9)
    # per-camera K with a single extrinsic
    got = project_pinhole(X[0], Kt, Rt[0], tt[0])
    for n in range(N):
        np.testing.assert_allclose(got[n].numpy(), naive_pinhole(X[0].numpy(), K[n], R[0], t[0]), atol=1e-9)


def test_pinhole_gradcheck():
    K, R, t = random_camera(seed=6)
    Kt, Rt, tt = (torch.from_numpy(a) for a in (K, R, t))
    X = body_points(5).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: project_pinhole(x, Kt, Rt, tt), (X,))
    tg = tt.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda tr: project_pinhole(X.detach(), Kt, Rt, tr), (tg,))


def test_pinhole_intrinsics():
    K = pinhole_intrinsics(500.0, (240, 320), dtype=F64)
    torch.testing.assert_close(K, torch.tensor([[500.0, 0, 159.5], [0, 500.0, 119.5], [0, 0, 1]], dtype=F64))
    Kb = pinhole_intrinsics(torch.tensor([100.0, 200.0]), (10, 20), principal_point=(3.0, 4.0))
    assert Kb.shape == (2, 3, 3) and Kb[1, 1, 1] == 200.0 and Kb[0, 0, 2] == 3.0 and Kb[0, 1, 2] == 4.0


# ------------------------------------------------------------------------------------------------
# weak perspective
# ------------------------------------------------------------------------------------------------


def test_weak_perspective_matches_formula_and_batches():
    N, J = 3, 5
    _, R, _ = random_camera(N, seed=7)
    Rt = torch.from_numpy(R)
    s = torch.tensor([50.0, 80.0, 120.0], dtype=F64)
    tr = torch.tensor([[10.0, 20.0], [30.0, -5.0], [0.0, 0.0]], dtype=F64)
    cam = WeakPerspectiveCamera(s, tr, Rt, image_size=(64, 48))
    X = body_points(J)
    got = cam.project(X)
    assert got.shape == (N, J, 2)
    for n in range(N):
        for j in range(J):
            ref = s[n].item() * (R[n] @ X[j].numpy())[:2] + tr[n].numpy()
            np.testing.assert_allclose(got[n, j].numpy(), ref, atol=1e-10)
    torch.testing.assert_close(cam.to_camera(X), X @ Rt.transpose(-1, -2))
    assert torch.autograd.gradcheck(lambda x: cam.project(x), (X.clone().requires_grad_(True),))


def test_weak_perspective_equals_pinhole_on_reference_plane():
    # points on the vertical plane through the axis that faces the camera (depth = distance)
    theta, d, h = 0.7, 4.0, 1.1
    pin = upright_camera(theta, d, h, (120, 160), focal=300.0, dtype=F64)
    weak = upright_camera(theta, d, h, (120, 160), scale=300.0 / d, dtype=F64)
    g = _gen(8)
    a, b = torch.rand(10, generator=g, dtype=F64) - 0.5, 2 * torch.rand(10, generator=g, dtype=F64)
    right, up = ry(theta) @ torch.tensor([1.0, 0, 0], dtype=F64), torch.tensor([0, 1.0, 0], dtype=F64)
    X = a[:, None] * right + b[:, None] * up
    torch.testing.assert_close(weak.project(X), pin.project(X))
    # the default weak-perspective scale is that of the default field of view
    default = upright_camera(theta, d, h, (120, 160), dtype=F64)
    f = 60.0 / math.tan(DEFAULT_VERTICAL_FOV / 2)
    assert default.scale.item() == pytest.approx(f / d)
    torch.testing.assert_close(default.project(X), upright_camera(theta, d, h, (120, 160), focal=f, dtype=F64).project(X))


# ------------------------------------------------------------------------------------------------
# upright cameras
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("focal", [400.0, None])
def test_world_up_is_image_up(focal):
    headings = torch.linspace(-math.pi, math.pi, 7, dtype=F64)
    cam = upright_camera(headings, 5.0, 1.0, (240, 320), focal)
    low = torch.tensor([[0.2, 0.3, -0.1]], dtype=F64)
    high = low + torch.tensor([0.0, 1.0, 0.0], dtype=F64)
    v_low, v_high = cam.project(low)[..., 0, 1], cam.project(high)[..., 0, 1]
    assert torch.all(v_high < v_low)
    # the point of the axis at camera height is the image centre
    torch.testing.assert_close(cam.project(torch.tensor([[0.0, 1.0, 0.0]], dtype=F64))[:, 0],
                               torch.tensor([159.5, 119.5], dtype=F64).expand(7, 2))


def test_heading_zero_sees_subject_from_front():
    cam = upright_camera(0.0, 5.0, 1.0, (240, 320), 400.0, dtype=F64)
    torch.testing.assert_close(cam.pose.center, torch.tensor([0.0, 1.0, 5.0], dtype=F64))
    uv = cam.project(torch.tensor([[0.0, 1.0, 0.0], [0.3, 1.0, 0.0], [0.0, 1.0, 1.0]], dtype=F64))
    assert uv[1, 0] > uv[0, 0]  # world +X is image right
    assert cam.to_camera(torch.tensor([[0.0, 1.0, 1.0]], dtype=F64))[0, 2] == pytest.approx(4.0)  # +Z is nearer
    left = side_camera(5.0, 1.0, (240, 320), 400.0, dtype=F64)
    torch.testing.assert_close(left.pose.center, torch.tensor([5.0, 1.0, 0.0], dtype=F64))
    right = side_camera(5.0, 1.0, (240, 320), 400.0, side="right", dtype=F64)
    torch.testing.assert_close(right.pose.center, torch.tensor([-5.0, 1.0, 0.0], dtype=F64))
    # the left-side camera looks along -X: the subject's front (+Z) is on the image left
    uv = left.project(torch.tensor([[0.0, 1.0, 0.0], [0.0, 1.0, 0.3]], dtype=F64))
    assert uv[1, 0] < uv[0, 0]


@pytest.mark.parametrize("focal", [350.0, None])
def test_heading_rotation_consistency(focal):
    thetas = [0.0, 0.4, -1.3, 2.9]
    X = body_points(12)
    base = upright_camera(0.0, 6.0, 0.9, (100, 80), focal, dtype=F64).project(X)
    batched = upright_camera(torch.tensor(thetas, dtype=F64), 6.0, 0.9, (100, 80), focal)
    Xr = torch.stack([X @ ry(th).T for th in thetas])  # world rotated by Ry(theta)
    got = batched.project(Xr)
    for n in range(len(thetas)):
        torch.testing.assert_close(got[n], base)
        single = upright_camera(thetas[n], 6.0, 0.9, (100, 80), focal, dtype=F64)
        torch.testing.assert_close(single.project(Xr[n]), base)


def test_upright_rotation_matches_look_at():
    thetas = torch.tensor([0.0, 0.5, -2.0, math.pi], dtype=F64)
    d, h = 3.0, 1.4
    eye = torch.stack([d * torch.sin(thetas), torch.full_like(thetas, h), d * torch.cos(thetas)], -1)
    pose = look_at(eye, torch.tensor([0.0, h, 0.0], dtype=F64))
    torch.testing.assert_close(pose.R, upright_rotation(thetas), atol=1e-12, rtol=0)
    torch.testing.assert_close(pose.center, eye)
    cam = upright_camera(thetas, d, h, (10, 10), 10.0)
    torch.testing.assert_close(cam.t, pose.t, atol=1e-12, rtol=0)
    assert cam.R.dtype == F64  # dtype follows the heading tensor


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_upright_rotation_equals_kornias_axis_angle_rotation(dtype):
    """Ry comes from pytorch-kinematics' Rodrigues formula (motionbase.body.rotations), so the cameras
    need no kornia; away from kornia's small-angle branch (|θ| below about 1e-3) the two agree to the
    last bit, which keeps every camera at the headings the library uses as it was."""
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    thetas = torch.cat([torch.zeros(1), torch.linspace(-7.0, -0.002, 3001), torch.linspace(0.002, 7.0, 3001),
                        torch.deg2rad(torch.arange(-360.0, 361.0, 15.0))]).to(dtype)
    axis = torch.zeros(thetas.shape + (3,), dtype=dtype)
    axis[:, 1] = 1.0
    r0 = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=dtype))
    want = r0 @ axis_angle_to_rotation_matrix(axis * thetas[:, None]).transpose(-1, -2)
    assert torch.equal(upright_rotation(thetas), want)


def test_the_tracking_path_does_not_import_kornia():
    """kornia's package takes about 0.2 s to import; track.py's modules and the cameras they build do
    not need it (PinholeCamera.project imports it on first use)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "import motionbase.cli.track, motionbase.track.tracker\n"
            "from motionbase.render.camera import upright_camera\n"
            "upright_camera(0.5, 5.0, 1.0, (120, 160))\n"
            "print('kornia' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_look_at_general():
    g = _gen(9)
    eye = torch.randn(5, 3, generator=g, dtype=F64) * 4
    target = torch.randn(5, 3, generator=g, dtype=F64)
    pose = look_at(eye, target)
    assert isinstance(pose, CameraPose)
    eye3 = torch.eye(3, dtype=F64)
    torch.testing.assert_close(pose.R @ pose.R.transpose(-1, -2), eye3.expand(5, 3, 3))
    torch.testing.assert_close(torch.linalg.det(pose.R), torch.ones(5, dtype=F64))
    Xc = world_to_camera(target[:, None], pose.R, pose.t)[:, 0]
    torch.testing.assert_close(Xc[:, :2], torch.zeros(5, 2, dtype=F64), atol=1e-12, rtol=0)
    assert torch.all(Xc[:, 2] > 0)
    # world up projects upwards in the image (negative camera y)
    assert torch.all((pose.R @ torch.tensor([0.0, 1.0, 0.0], dtype=F64))[:, 1] < 0)


def test_upright_camera_device_dtype(device, dtype):
    cam = upright_camera(torch.zeros(3, device=device, dtype=dtype), 4.0, 1.0, (32, 32), 50.0)
    assert cam.R.device.type == device.type and cam.K.dtype == dtype
    out = cam.project(body_points(4).to(device, dtype))
    assert out.shape == (3, 4, 2) and out.dtype == dtype
    weak = upright_camera(0.0, 4.0, 1.0, (32, 32), dtype=dtype, device=device)
    assert weak.project(body_points(4).to(device, dtype)).device.type == device.type


# ------------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------------


def test_errors():
    K, R, t = (torch.from_numpy(a) for a in random_camera(seed=11))
    cam = PinholeCamera(K, R, t)
    with pytest.raises(ShapeError, match=r"points must have shape \(\.\.\., \*, 3\), got \(5, 2\)"):
        cam.project(torch.zeros(5, 2, dtype=F64))
    with pytest.raises(ShapeError, match=r"points must have at least 2 dimensions, got shape \(3,\)"):
        cam.project(torch.zeros(3, dtype=F64))
    with pytest.raises(DTypeError, match="points must be a floating-point tensor"):
        cam.project(torch.zeros(4, 3, dtype=torch.long))
    with pytest.raises(ShapeError, match=r"K must have shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        PinholeCamera(torch.zeros(3, 4), R, t)
    with pytest.raises(ShapeError, match=r"t must have shape \(\.\.\., 3\), got \(2,\)"):
        PinholeCamera(K, R, torch.zeros(2, dtype=F64))
    with pytest.raises(ConfigError, match="R must hold rotation matrices"):
        PinholeCamera(K, 2 * R, t)
    with pytest.raises(ConfigError, match="R must hold rotation matrices.*det in"):
        PinholeCamera(K, -R, t)
    skew = K.clone()
    skew[0, 1] = 3.0
    with pytest.raises(ConfigError, match="skew"):
        PinholeCamera(skew, R, t)
    with pytest.raises(ConfigError, match="last row"):
        PinholeCamera(torch.ones(3, 3, dtype=F64).triu() * torch.tensor([[1, 0, 1], [0, 1, 1], [0, 0, 2]]), R, t)
    with pytest.raises(ShapeError, match=r"do not broadcast: K \(2,\), R \(3,\)"):
        PinholeCamera(K.expand(2, 3, 3), R.expand(3, 3, 3), t)
    with pytest.raises(ShapeError, match="do not broadcast"):
        PinholeCamera(K, R.expand(3, 3, 3), t).project(torch.zeros(2, 5, 3, dtype=F64))
    with pytest.raises(ConfigError, match="image_size must be"):
        PinholeCamera(K, R, t, image_size=(10,))
    with pytest.raises(ConfigError, match="distance must be a positive finite number, got -1"):
        upright_camera(0.0, -1.0, 1.0, (10, 10))
    with pytest.raises(ConfigError, match="not both"):
        upright_camera(0.0, 1.0, 1.0, (10, 10), focal=10.0, scale=2.0)
    with pytest.raises(ConfigError, match="side must be 'left' or 'right', got 'top'"):
        side_camera(1.0, 1.0, (10, 10), side="top")
    with pytest.raises(ConfigError, match="eye and target coincide"):
        look_at(torch.zeros(3), torch.zeros(3))
    with pytest.raises(ConfigError, match="parallel to up"):
        look_at(torch.zeros(3), torch.tensor([0.0, 2.0, 0.0]))
    with pytest.raises(ConfigError, match="scale must be positive"):
        WeakPerspectiveCamera(0.0, torch.zeros(2), torch.eye(3))
    with pytest.raises(ShapeError, match=r"translation must have shape \(\.\.\., 2\), got \(3,\)"):
        project_weak_perspective(torch.zeros(2, 3), torch.ones(()), torch.zeros(3), torch.eye(3))


def test_project_segments_radii_follow_the_camera():
    from motionbase.render.camera import project_segments, upright_camera

    joints = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 1.0]]], dtype=torch.float64)
    start, end = torch.tensor([0, 1]), torch.tensor([1, 2])
    radius = torch.tensor([0.1, 0.05], dtype=torch.float64)
    weak = upright_camera(0.0, 5.0, 0.0, (100, 100), dtype=torch.float64)
    a, b, r = project_segments(joints, start, end, radius, weak)
    torch.testing.assert_close(a, weak.project(joints)[:, start])
    torch.testing.assert_close(r, (radius * weak.scale).expand(1, 2))
    pin = upright_camera(0.0, 5.0, 0.0, (100, 100), focal=200.0, dtype=torch.float64)
    _, _, r = project_segments(joints, start, end, radius, pin)
    z = pin.to_camera(joints)[0, :, 2]
    want = radius * 200.0 / (0.5 * (z[start] + z[end]))
    torch.testing.assert_close(r[0], want)
    batch = upright_camera(torch.zeros(2, dtype=torch.float64), 5.0, 0.0, (100, 100))
    with pytest.raises(ShapeError, match="needs one camera"):
        project_segments(joints, start, end, radius, batch)


def test_default_focal_is_the_default_field_of_view():
    from motionbase.render.camera import default_focal

    assert default_focal(240) == pytest.approx(120 / math.tan(DEFAULT_VERTICAL_FOV / 2), rel=1e-15)
    for bad in (0, -5, True, "240"):
        with pytest.raises(ConfigError, match="image_height"):
            default_focal(bad)


def _body(seed: int, n: int = 3, dtype=F64) -> torch.Tensor:
    """n root-relative bodies of 5 joints within half a metre of the root, the root at the origin."""
    j = (torch.rand(n, 5, 3, generator=_gen(seed), dtype=F64) - 0.5).to(dtype)
    return j - j[:, :1]


def test_perspective_segments_are_a_pinhole_camera_at_the_place(dtype):
    """Against a PinholeCamera (kornia's projection) that sees the root at distance D and Y below
    its axis with focal s·D, moved so that the root's image sits where the weak camera puts it."""
    from motionbase.render.camera import perspective_segments, project_segments

    joints = _body(0, dtype=dtype)
    start, end = torch.tensor([0, 1, 1, 3]), torch.tensor([1, 2, 3, 4])
    radius = torch.tensor([0.1, 0.05, 0.07, 0.04], dtype=dtype)
    weak = upright_camera(0.0, 5.0, 0.0, (256, 256), dtype=dtype)
    at = torch.tensor([[4.0, 0.9], [6.5, -0.2], [3.0, 0.0]], dtype=dtype)
    a, b, r = perspective_segments(joints, start, end, radius, weak, at)
    s, (cx, cy) = float(weak.scale), weak.translation.tolist()
    tol = dict(rtol=1e-5, atol=1e-4) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-10)
    for i, (D, Y) in enumerate(at.tolist()):
        K = pinhole_intrinsics(s * D, (256, 256), (cx, cy), dtype=F64)
        cam = PinholeCamera(K, weak.R.to(F64), torch.tensor([0.0, Y, D], dtype=F64))
        uv = cam.project(joints[i].to(F64)) - torch.tensor([0.0, s * Y], dtype=F64)
        torch.testing.assert_close(a[i].to(F64), uv[start], **tol)
        torch.testing.assert_close(b[i].to(F64), uv[end], **tol)
        z = cam.to_camera(joints[i].to(F64))[:, 2]
        torch.testing.assert_close(r[i].to(F64), radius.to(F64) * s * D / (0.5 * (z[start] + z[end])), **tol)
    # one place for every body = that place in every row
    one = perspective_segments(joints, start, end, radius, weak, at[1])
    rows = perspective_segments(joints, start, end, radius, weak, at[1].expand(3, 2))
    for x, y in zip(one, rows):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    # D = inf is the weak camera, bit for bit, wherever it is in the batch
    inf = at.clone()
    inf[1] = torch.tensor([math.inf, 3.0])
    mixed = perspective_segments(joints, start, end, radius, weak, inf)
    plain = project_segments(joints, start, end, radius, weak)
    for x, y in zip(mixed, plain):
        torch.testing.assert_close(x[1], y[1], rtol=0, atol=0)
    for x, y in zip(mixed, (a, b, r)):
        torch.testing.assert_close(x[[0, 2]], y[[0, 2]], rtol=0, atol=0)


def test_perspective_segments_near_limbs_larger_and_lower():
    from motionbase.render.camera import perspective_segments

    # two feet a metre below the root, one 0.4 m nearer the camera (camera z), one 0.4 m farther
    weak = upright_camera(0.0, 5.0, 0.0, (256, 256), dtype=F64)
    cam_to_world = weak.R.T
    feet = torch.stack([torch.zeros(3, dtype=F64), cam_to_world @ torch.tensor([0.0, 1.0, -0.4], dtype=F64),
                        cam_to_world @ torch.tensor([0.0, 1.0, 0.4], dtype=F64)])[None]
    start, end = torch.tensor([0, 0]), torch.tensor([1, 2])
    radius = torch.tensor([0.05, 0.05], dtype=F64)
    _, b, r = perspective_segments(feet, start, end, radius, weak, torch.tensor([5.0, 0.9], dtype=F64))
    assert float(b[0, 0, 1]) > float(b[0, 1, 1]) + 1.0  # the near foot lower in the image (v down)
    assert float(r[0, 0]) > float(r[0, 1])
    _, b, r = perspective_segments(feet, start, end, radius, weak, torch.tensor([math.inf, 0.9], dtype=F64))
    assert float(b[0, 0, 1]) == float(b[0, 1, 1]) and float(r[0, 0]) == float(r[0, 1])


def test_perspective_segments_gradcheck():
    from motionbase.render.camera import perspective_segments

    weak = upright_camera(0.0, 5.0, 0.0, (256, 256), dtype=F64)
    start, end = torch.tensor([0, 1, 1]), torch.tensor([1, 2, 3])
    radius = torch.tensor([0.1, 0.05, 0.07], dtype=F64)
    joints = _body(1, 2)[:, :4].clone().requires_grad_()
    at = torch.tensor([[4.0, 0.9], [6.0, 0.3]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda j, p: perspective_segments(j, start, end, radius, weak, p), (joints, at))
    # rows at D = inf have finite gradients (weak perspective; the unused branch does not leak NaN)
    at_inf = torch.tensor([[math.inf, 0.0], [6.0, 0.3]], dtype=F64)
    a, b, r = perspective_segments(joints, start, end, radius, weak, at_inf)
    (a.sum() + b.sum() + r.sum()).backward()
    assert bool(torch.isfinite(joints.grad).all())


def test_perspective_segments_errors():
    from motionbase.render.camera import perspective_segments

    weak = upright_camera(0.0, 5.0, 0.0, (256, 256), dtype=F64)
    joints, start, end = _body(2), torch.tensor([0]), torch.tensor([1])
    radius = torch.tensor([0.1], dtype=F64)
    with pytest.raises(ShapeError, match=r"at must have shape \(2,\) or \(3, 2\), got \(2, 2\)"):
        perspective_segments(joints, start, end, radius, weak, torch.ones(2, 2, dtype=F64))
    with pytest.raises(ShapeError, match=r"at must have shape \(\.\.\., 2\)"):
        perspective_segments(joints, start, end, radius, weak, torch.ones(3, dtype=F64))
    for bad in (0.0, -1.0, math.nan, -math.inf):
        with pytest.raises(ConfigError, match="distance D must be positive"):
            perspective_segments(joints, start, end, radius, weak, torch.tensor([bad, 0.0], dtype=F64))
    with pytest.raises(ConfigError, match="height Y below the optical axis must be finite"):
        perspective_segments(joints, start, end, radius, weak, torch.tensor([5.0, math.nan], dtype=F64))
    with pytest.raises(ShapeError, match="joints must have shape"):
        perspective_segments(joints[0], start, end, radius, weak, torch.tensor([5.0, 0.0], dtype=F64))
    batch = upright_camera(torch.zeros(2, dtype=F64), 5.0, 0.0, (100, 100))
    with pytest.raises(ShapeError, match="needs one camera"):
        perspective_segments(joints, start, end, radius, batch, torch.tensor([5.0, 0.0], dtype=F64))
