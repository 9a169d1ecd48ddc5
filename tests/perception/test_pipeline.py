"""Pipeline stages of paper section 3.3 against closed forms and synthetic frames."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from eyegrasp.augment import augment, gaussian_noise
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from services.perception import pipeline as pl
from services.perception.frame import Frame, Intrinsics, check_transform
from services.perception.synthetic import Sphere, d435_intrinsics, look_at, render

K = Intrinsics(640, 480, 600.0, 610.0, 319.5, 239.5)


def rot(axis: str, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def test_back_project_closed_form() -> None:
    # principal point -> on the optical axis; one focal length right/down -> 45 deg.
    u = np.array([319.5, 319.5 + 600.0, 319.5, 0.0])
    v = np.array([239.5, 239.5, 239.5 + 610.0, 0.0])
    z = np.array([1.0, 2.0, 0.5, 3.0])
    P = pl.back_project(u, v, z, K)
    np.testing.assert_allclose(P[0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(P[1], [2, 0, 2], atol=1e-12)
    np.testing.assert_allclose(P[2], [0, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(P[3], [-319.5 * 3 / 600, -239.5 * 3 / 610, 3], atol=1e-12)


def test_back_project_inverts_projection_with_distortion() -> None:
    rng = np.random.default_rng(1)
    Kd = Intrinsics(640, 480, 612.0, 611.0, 314.0, 238.0, (0.08, -0.15, 0.001, -0.0008, 0.05))
    P = np.c_[rng.uniform(-0.2, 0.2, (500, 2)), rng.uniform(0.3, 1.5, 500)]
    uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), Kd.K, np.array(Kd.distortion))
    uv = uv.reshape(-1, 2)
    back = pl.back_project(uv[:, 0], uv[:, 1], P[:, 2], Kd)
    # cv2.undistortPoints iterates: sub-micrometre at these distortions.
    assert np.abs(back - P).max() < 1e-6
    # ignoring the distortion would be millimetres off: the test can fail.
    plain = pl.back_project(uv[:, 0], uv[:, 1], P[:, 2], Intrinsics(640, 480, 612, 611, 314, 238))
    assert np.abs(plain - P).max() > 1e-3


def test_transform_points_matches_homogeneous_product_and_does_not_modify() -> None:
    rng = np.random.default_rng(2)
    T = np.eye(4)
    T[:3, :3] = rot("z", 0.7) @ rot("x", -1.1)
    T[:3, 3] = [0.3, -0.2, 0.5]
    P = rng.normal(size=(100, 3))
    P0 = P.copy()
    out = pl.transform_points(P, T)
    ref = (T @ np.c_[P, np.ones(100)].T).T[:, :3]
    np.testing.assert_allclose(out, ref, atol=1e-14)
    np.testing.assert_array_equal(P, P0)
    with pytest.raises(InvalidArgument, match="rigid"):
        pl.transform_points(P, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(InvalidArgument):
        check_transform(np.full((4, 4), np.nan), "T")


def test_box_pixels_margin_and_validity() -> None:
    depth = np.zeros((10, 20), np.float32)
    depth[2:5, 3:8] = 1.0
    depth[3, 4] = np.nan
    depth[4, 7] = 5.0  # beyond depth_max
    u, v, z = pl.box_pixels(depth, (4, 3, 6, 4), margin=1, depth_max=3.0)
    # box [4,6)x[3,4) grown by 1 -> [3,7)x[2,5): 12 pixels, minus the NaN one
    assert len(z) == 11 and set(u) <= {3, 4, 5, 6} and set(v) <= {2, 3, 4}
    assert np.all(z == 1.0)
    # margin clipped at the image edge; box outside the image
    u, v, z = pl.box_pixels(depth, (0, 0, 2, 2), margin=50, depth_max=10)
    assert len(z) == 3 * 5 - 1
    with pytest.raises(FailedPrecondition, match="outside"):
        pl.box_pixels(depth, (30, 0, 40, 5))
    with pytest.raises(InvalidArgument):
        pl.box_pixels(depth, (5, 5, 4, 6))


def test_chop_box_counts() -> None:
    P = np.array([[0, 0, 0], [0.5, 0.5, 0.5], [1, 1, 1], [1.0001, 0, 0], [0, 0, -0.1]])
    out = pl.chop_box(P, pl.ChopBox((0, 0, 0), (1, 1, 1)))
    np.testing.assert_array_equal(out, P[:3])
    with pytest.raises(InvalidArgument):
        pl.ChopBox((0, 0, 1), (1, 1, 1))


def test_statistical_outlier_removal_removes_far_points_only() -> None:
    rng = np.random.default_rng(3)
    cluster = rng.normal(0, 0.01, (2000, 3))
    far = np.array([[0.5, 0, 0], [0, -0.6, 0.1], [0.3, 0.3, 0.3]])
    out = pl.remove_outliers(np.r_[cluster, far], 20, 2.0)
    assert not any(np.any(np.all(out == f, axis=1)) for f in far)
    assert len(out) >= 0.9 * len(cluster)
    np.testing.assert_array_equal(pl.remove_outliers(far, 0, 2.0), far)  # off


@pytest.mark.parametrize("method", ["random", "farthest"])
def test_sample_points_exact_count_and_seeded(method: str) -> None:
    rng = np.random.default_rng(4)
    P = rng.uniform(-1, 1, (5000, 3))
    a = pl.sample_points(P, 3000, method, 7)
    b = pl.sample_points(P, 3000, method, 7)
    c = pl.sample_points(P, 3000, method, 8)
    assert a.shape == (3000, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # without replacement: distinct points, all from the input
    assert len(np.unique(a, axis=0)) == 3000
    Pf = P.astype(np.float32)
    assert all(np.any(np.all(Pf == p, axis=1)) for p in a[:50])


def test_farthest_covers_better_than_random() -> None:
    import open3d as o3d

    rng = np.random.default_rng(5)
    # dense blob plus a sparse region: FPS must still reach the sparse part evenly.
    P = np.r_[rng.normal(0, 0.01, (20000, 3)), rng.uniform(0.2, 0.4, (500, 3))]
    cover = {}
    for m in ("random", "farthest"):
        S = pl.sample_points(P, 600, m, 0)
        tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(S.astype(np.float64))))
        d = [np.sqrt(tree.search_knn_vector_3d(p, 1)[2][0]) for p in P[::20]]
        cover[m] = max(d)
    assert cover["farthest"] < 0.5 * cover["random"]


def test_sample_points_with_replacement_and_minimum() -> None:
    P = np.arange(30, dtype=float).reshape(10, 3)
    S = pl.sample_points(P, 25, "random", 0, min_points=5)
    assert S.shape == (25, 3)
    # every original point kept at least once
    assert len(np.unique(S, axis=0)) == 10
    with pytest.raises(FailedPrecondition, match="too few points: 10"):
        pl.sample_points(P, 25, "random", 0, min_points=11)
    with pytest.raises(InvalidArgument):
        pl.sample_points(P, 25, "nearest", 0)


def _ball_frame(centre=(0.5, 0.05, 0.04), r=0.04, **kw) -> tuple[Frame, Sphere]:
    ball = Sphere(centre, r)
    T = look_at(np.array([0.2, 0.0, 0.40]), np.array(centre))
    return render([ball], T, d435_intrinsics(), **kw), ball


def _box_of(frame: Frame, sid: int = 1) -> tuple[float, float, float, float]:
    vv, uu = np.nonzero(frame.segmentation == sid)
    return (uu.min(), vv.min(), uu.max() + 1, vv.max() + 1)


def test_object_cloud_sphere_on_table_exact() -> None:
    frame, ball = _ball_frame()
    params = pl.CloudParams(num_points=3000, margin_px=10,
                            chop=pl.ChopBox((0.0, -0.5, 0.003), (1.0, 0.5, 0.5)),
                            outlier_neighbors=20, outlier_std_ratio=2.0)
    res = pl.object_cloud(frame.validate(), _box_of(frame), params, rng=0)
    assert res.xyz.shape == (3000, 3) and res.xyz.dtype == np.float32
    # the box with margin holds table pixels; the chop box removed all of them
    assert res.stage_counts["box"] > res.stage_counts["chop"] > 1000
    dist = np.linalg.norm(res.xyz - np.array(ball.centre), axis=1)
    # exact depth: every point on the sphere to float32 precision (1e-6 m at 0.5 m)
    assert np.abs(dist - ball.radius).max() < 2e-6
    # the visible cap faces the camera: its centroid is displaced towards it
    to_cam = np.array([0.2, 0.0, 0.40]) - np.array(ball.centre)
    assert (res.centroid - np.array(ball.centre)) @ to_cam > 0


def test_object_cloud_bad_inputs() -> None:
    frame, _ = _ball_frame()
    box = _box_of(frame)
    far_chop = pl.CloudParams(chop=pl.ChopBox((2.0, 2.0, 2.0), (3.0, 3.0, 3.0)))
    with pytest.raises(FailedPrecondition, match="outside the chop box"):
        pl.object_cloud(frame, box, far_chop)
    with pytest.raises(FailedPrecondition, match="too few points"):
        pl.object_cloud(frame, box, pl.CloudParams(min_points=10**6,
                                                   chop=pl.ChopBox((0, -1, 0.003), (1, 1, 1))))
    frame.T_base_camera = None
    with pytest.raises(FailedPrecondition, match="unknown camera pose"):
        pl.object_cloud(frame, box, pl.CloudParams())


def test_frame_validation_rejects_bad_depth() -> None:
    frame, _ = _ball_frame()
    frame.depth = np.zeros_like(frame.depth)
    with pytest.raises(FailedPrecondition, match="all zero"):
        frame.validate()
    frame.depth = np.full_like(frame.depth, np.nan)
    with pytest.raises(FailedPrecondition, match="all NaN"):
        frame.validate()
    frame.depth = np.ones((10, 10), np.float32)
    with pytest.raises(InvalidArgument, match="intrinsics"):
        frame.validate()
    with pytest.raises(InvalidArgument, match="unknown camera"):
        Intrinsics(640, 480, 0.0, 600, 320, 240)
    with pytest.raises(InvalidArgument, match="unknown camera"):
        Intrinsics(640, 480, np.nan, 600, 320, 240)


def test_gaussian_noise_statistics_and_seed() -> None:
    P = np.zeros((3000, 3), np.float32)
    P0 = P.copy()
    a = gaussian_noise(P, 0.002, 0)
    np.testing.assert_array_equal(P, P0)
    np.testing.assert_array_equal(a, gaussian_noise(P, 0.002, 0))
    assert not np.array_equal(a, gaussian_noise(P, 0.002, 1))
    # sample std of 9000 N(0, sigma^2) draws: within 3 % of sigma (about 4 standard errors)
    assert abs(a.std() - 0.002) < 0.03 * 0.002 and abs(a.mean()) < 1e-4
    batch = augment(P + 1.0, 4, 0.001, seed=3, shift_sigma=0.01)
    assert batch.shape == (4, 3000, 3)
    # the common shift moves the mean by ~N(0, 0.01^2): copies differ in their means
    assert np.ptp(batch.mean(axis=1)[:, 0]) > 1e-3
    with pytest.raises(InvalidArgument):
        gaussian_noise(P, -1.0)
    with pytest.raises(InvalidArgument):
        gaussian_noise(np.full((3, 3), np.nan))


def test_organized_outlier_filter_removes_flying_pixels_and_specks() -> None:
    """Flying pixels (depth halfway between an edge's two sides) and an isolated
    speck go; the surface stays. Checked against the known corrupted pixels."""
    frame, ball = _ball_frame()
    rng = np.random.default_rng(0)
    seg = frame.segmentation
    edge = (seg == 1) & ~np.roll(seg == 1, 2, axis=1)       # right-hand silhouette pixels
    vv, uu = np.nonzero(edge)
    pick = rng.choice(len(vv), 25, replace=False)
    fly = (vv[pick], uu[pick])
    frame.depth[fly] *= 1.15                                 # pushed 15 % back: mid-air
    speck = (int(vv.mean()) - 60, int(uu.mean()))
    frame.depth[speck] = 0.25                                # alone, in front of the table
    box = _box_of(frame)
    u, v, z = pl.box_pixels(frame.depth, (box[0], box[1] - 70, box[2], box[3]), 10, 0.05, 2.0)
    P = pl.transform_points(pl.back_project(u, v, z, frame.intrinsics), frame.T_base_camera)
    inside = pl.chop_mask(P, pl.ChopBox((0.0, -0.5, 0.003), (1.0, 0.5, 0.5)))
    keep = pl.remove_outliers_organized(P[inside], u[inside], v[inside], 1, 2.0)
    kept_px = set(zip(v[inside][keep].astype(int), u[inside][keep].astype(int), strict=True))
    assert speck not in kept_px
    removed_fly = sum((a, b) not in kept_px for a, b in zip(*fly, strict=True))
    assert removed_fly >= 20                                 # most flying pixels removed
    kept = P[inside][keep]
    dist = np.abs(np.linalg.norm(kept - np.array(ball.centre), axis=1) - ball.radius)
    assert np.mean(dist < 1e-4) > 0.99 and keep.mean() > 0.9  # surface kept
    with pytest.raises(InvalidArgument):
        pl.CloudParams(outlier_method="median")


@pytest.mark.parametrize("method", ["organized", "open3d"])
def test_object_cloud_both_outlier_methods(method: str) -> None:
    frame, ball = _ball_frame()
    params = pl.CloudParams(outlier_method=method,
                            chop=pl.ChopBox((0.0, -0.5, 0.003), (1.0, 0.5, 0.5)))
    res = pl.object_cloud(frame, _box_of(frame), params, 0)
    dist = np.linalg.norm(res.xyz - np.array(ball.centre), axis=1)
    assert np.abs(dist - ball.radius).max() < 2e-6
    assert res.stage_counts["outliers"] > 0.85 * res.stage_counts["chop"]


def test_invalid_depth_pixels_are_skipped_not_fatal() -> None:
    frame, ball = _ball_frame()
    box = _box_of(frame)
    vv, uu = np.nonzero(frame.segmentation == 1)
    frame.depth[vv[::7], uu[::7]] = -1.0
    frame.depth[vv[1::7], uu[1::7]] = np.inf
    frame.depth[vv[2::7], uu[2::7]] = np.nan
    res = pl.object_cloud(frame.validate(), box,
                          pl.CloudParams(chop=pl.ChopBox((0.0, -0.5, 0.003), (1.0, 0.5, 0.5))))
    dist = np.linalg.norm(res.xyz - np.array(ball.centre), axis=1)
    assert np.abs(dist - ball.radius).max() < 2e-6
    assert res.stage_counts["chop"] < len(vv)   # the bad pixels were not used


def test_the_mask_keeps_a_half_hidden_object_and_drops_its_occluder() -> None:
    """A ball mostly hidden behind a taller cylinder: the ball's box holds more of the
    cylinder's surface than of the ball, so the box alone (stage 5b: the largest surface)
    gives the cylinder's points; restricted to the ball's mask (``use_mask``, the
    service's default) every point is on the ball."""
    from services.perception.synthetic import Cylinder

    ball = Sphere((0.5, 0.05, 0.04), 0.04)
    post = Cylinder((0.40, 0.05), 0.035, 0.0, 0.15)  # between the camera and the ball
    frame = render([ball, post], look_at(np.array([0.2, 0.0, 0.40]), np.array(ball.centre)),
                   d435_intrinsics()).validate()
    mask = frame.segmentation == 1
    box = _box_of(frame, 1)
    u0, v0, u1, v1 = (int(b) for b in box)
    in_box = frame.segmentation[v0:v1, u0:u1]
    assert (in_box == 2).sum() > (in_box == 1).sum() > 200  # more occluder than ball in the box
    params = pl.CloudParams(num_points=3000, margin_px=8,
                            chop=pl.ChopBox((0.0, -0.5, 0.003), (1.0, 0.5, 0.5)))
    on_ball = lambda xyz: np.abs(np.linalg.norm(xyz - np.array(ball.centre), axis=1) - ball.radius) < 1e-4  # noqa: E731
    boxed = pl.object_cloud(frame, box, params, rng=0, mask=mask)
    assert on_ball(boxed.xyz).mean() < 0.5  # the occluder's top taken for the object
    masked = pl.object_cloud(frame, box, dataclasses.replace(params, use_mask=True), rng=0, mask=mask)
    assert on_ball(masked.xyz).all()
    from services.perception.options import PerceptionOptions
    assert PerceptionOptions().use_mask is True
