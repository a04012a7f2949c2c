"""The LiDAR pipeline on constructed scans: ray casting, truncation, NMS clustering, circle fit, tracking."""
import numpy as np
import pytest

from pierflow.deploy import lidar


def _beam_towards(pose, point, n_beams=lidar.N_BEAMS):
    bearing = np.arctan2(point[1] - pose[1], point[0] - pose[0]) - pose[2]
    ang = lidar.beam_angles(n_beams)
    return int(np.argmin(np.abs(np.angle(np.exp(1j * (ang - bearing))))))


def test_scan_hits_first_surface_and_occludes():
    pose = np.array([0.0, 0.0, 0.3])
    near = [1.0, 0.0, 0.0, 0.0, 0.2]
    far = [2.5, 0.0, 0.0, 0.0, 0.3]        # right behind the near one
    r = lidar.scan(pose, np.array([near, far]), noise=0.0)
    i = _beam_towards(pose, near)
    assert r[i] == pytest.approx(0.8, abs=1e-3)          # centre distance minus radius (0.5 deg beams)
    # the far disk is fully hidden behind the near one except its rims: few beams see it
    ranges, ids = lidar._cast(pose, np.array([near, far]), lidar.N_BEAMS)
    assert (ids == 0).sum() > (ids == 1).sum()
    # a beam pointing away hits nothing
    j = _beam_towards(pose, [-1.0, 0.0])
    assert np.isinf(r[j])


def test_scan_truncates_to_valid_window_and_adds_noise():
    pose = np.zeros(3)
    too_far = np.array([[3.5, 0.0, 0.0, 0.0, 0.3]])          # surface at 3.2 m > 3.0 m
    assert np.isinf(lidar.scan(pose, too_far, noise=0.0)).all()
    too_near = np.array([[0.2, 0.0, 0.0, 0.0, 0.05]])        # every return within 0.15-0.2 m < 0.25 m
    assert np.isinf(lidar.scan(pose, too_near, noise=0.0)).all()
    ok = np.array([[2.0, 0.0, 0.0, 0.0, 0.3]])
    clean = lidar.scan(pose, ok, noise=0.0)
    noisy = lidar.scan(pose, ok, noise=0.02, rng=np.random.default_rng(1))
    hit = np.isfinite(clean)
    assert hit.sum() >= 10
    d = noisy[hit] - clean[hit]
    assert 0.005 < np.std(d) < 0.04 and np.isfinite(noisy[hit]).all()


def test_nms_clusters_separates_objects_and_drops_clutter():
    rng = np.random.default_rng(0)
    a = np.array([1.0, 0.0]) + 0.05 * rng.standard_normal((20, 2))
    b = np.array([1.0, 1.5]) + 0.05 * rng.standard_normal((15, 2))
    clutter = np.array([[3.0, -2.0], [3.02, -2.0]])          # two stray returns
    pts = np.vstack([a, b, clutter])
    clusters = lidar.nms_clusters(pts, threshold=0.5, min_points=3)
    assert len(clusters) == 2
    sets = sorted(map(frozenset, clusters), key=len, reverse=True)
    assert sets[0] == frozenset(range(20)) and sets[1] == frozenset(range(20, 35))
    # two points 0.3 m apart are one entity at a 0.5 m threshold, two at 0.2 m
    pair = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.01], [0.3, 0.01], [0.0, 0.02], [0.3, 0.02]])
    assert len(lidar.nms_clusters(pair, 0.5)) == 1
    assert len(lidar.nms_clusters(pair, 0.2)) == 2
    assert lidar.nms_clusters(np.zeros((0, 2))) == []


def test_circle_fit_recovers_centre_from_visible_arc():
    pose = np.zeros(3)
    truth = np.array([[1.8, 0.6, 0.0, 0.0, 0.3]])
    dets, pts = lidar.detect(pose, lidar.scan(pose, truth, noise=0.0))
    assert dets.shape == (1, 3)
    # the arc mean lies in front of the centre; the fit puts it back
    assert np.linalg.norm(pts.mean(0) - truth[0, :2]) > 0.15
    assert np.linalg.norm(dets[0, :2] - truth[0, :2]) < 0.02
    assert abs(dets[0, 2] - 0.3) < 0.02


def test_tracker_ema_velocity_and_stable_ids():
    tr = lidar.Tracker(alpha=0.3)
    v1, v2 = np.array([0.5, -0.2]), np.array([-0.4, 0.0])
    p1, p2 = np.array([1.0, 1.0]), np.array([2.0, -1.0])
    ids = None
    for k in range(8):
        t = 0.1 * k
        d = np.array([[*(p1 + v1 * t), 0.25], [*(p2 + v2 * t), 0.3]])
        out = tr.update(t, d[::-1] if k % 2 else d)          # order of detections must not matter
        now = sorted((tuple(np.round(x.pos, 6)), x.id) for x in tr.tracks)
        ids = ids or {i for _, i in now}
        assert {i for _, i in now} == ids
    assert len(out) == 2
    est = {round(o[4], 2): o for o in out}
    assert np.allclose(est[0.25][2:4], v1, atol=1e-9) and np.allclose(est[0.3][2:4], v2, atol=1e-9)


def test_tracker_ema_smooths_noise_and_coasts_then_forgets():
    rng = np.random.default_rng(3)
    v = np.array([0.3, 0.1])
    tr = lidar.Tracker(alpha=0.3)
    inst, est = [], []
    prev = None
    for k in range(60):
        t = 0.1 * k
        z = v * t + 0.01 * rng.standard_normal(2)
        out = tr.update(t, np.array([[*z, 0.25]]))
        if prev is not None and k > 10:
            inst.append((z - prev) / 0.1)
            est.append(out[0, 2:4])
        prev = z
    err_inst = np.std(np.array(inst) - v)
    err_ema = np.std(np.array(est) - v)
    assert err_ema < 0.6 * err_inst                        # the EMA really smooths
    # a lost object coasts at its velocity for MAX_MISSES frames, then is dropped
    t_last = 0.1 * 59
    for m in range(1, tr.max_misses + 2):
        out = tr.coast(t_last + 0.1 * m)
        if m <= tr.max_misses:
            assert len(out) == 1
            assert np.linalg.norm(out[0, :2] - (tr.tracks[0].pos + tr.tracks[0].vel * 0.1 * m)) < 1e-9
        else:
            assert len(out) == 0


def test_perception_errors_against_truth():
    pose = np.array([0.0, 0.0, np.pi / 4])
    truth = np.array([[1.4, 0.6, 0.0, 0.0, 0.25], [0.2, 2.0, 0.5, -0.3, 0.3], [6.0, 6.0, 0.0, 0.0, 0.3]])
    per = lidar.Perception(rng=np.random.default_rng(0))
    for k in range(10):
        q = truth.copy()
        q[:, :2] += q[:, 2:4] * 0.1 * k
        est = per.frame(0.1 * k, pose, q)
    ev = lidar.evaluate_frame(pose, est, q)
    assert ev["visible"] == 2 and ev["missed"] == 0 and ev["false"] == 0     # the far one is out of range
    assert max(ev["pos_err"]) < 0.05
    assert max(ev["vel_err"]) < 0.25


def test_nms_merges_obstacles_closer_than_the_threshold():
    """The paper's 0.5 m threshold cannot separate two disks whose surfaces nearly touch."""
    pose = np.zeros(3)
    apart = np.array([[2.0, -0.6, 0, 0, 0.25], [2.0, 0.6, 0, 0, 0.25]])     # surfaces 0.7 m apart
    close = np.array([[2.0, -0.3, 0, 0, 0.25], [2.0, 0.3, 0, 0, 0.25]])     # surfaces 0.1 m apart
    def found(truth):
        dets = lidar.detect(pose, lidar.scan(pose, truth, noise=0.0))[0]
        return [bool(len(dets)) and np.linalg.norm(dets[:, :2] - o[:2], axis=1).min() < 0.05 for o in truth]

    assert found(apart) == [True, True]
    assert found(close) != [True, True]      # merged into one wrong blob (its radius hits the 0.5 m bound)
