"""Batch estimator from per-window detections: coverage through 2-, 1- and 0-LED stretches, calibrated
uncertainty, and segmented solves stitched equal to one whole-flight solve (within the noise)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.cluster.schedule import ScheduleSettings
from evproc.estimate import estimate_batch, solve_flight
from evproc.kernels.camera import Camera
from evproc.pipelines import batch, batch_merged
from evproc.pipelines.constellation import ConstellationModel
from evproc.pipelines.temporal import FLAG_PREDICTED, FLAG_PRIOR_DOMINATED
from evproc.pipelines.windows import POSE_COLUMNS

STEP_US = 20_000
LEDS = np.array([[0.18, 0.18, -0.02], [0.18, -0.18, -0.02], [-0.18, -0.18, -0.02], [-0.18, 0.18, -0.02]])


def _flight(rng, n, lens="pinhole"):
    """Truth, per-window pose rows and blob rows of a synthetic flight 3-9 m from the camera."""
    tt = np.arange(n) * STEP_US * 1e-6
    t = np.stack([0.8 * np.sin(1.1 * tt), 0.2 + 0.3 * np.cos(0.8 * tt), 6.0 + 3.0 * np.sin(0.5 * tt)], axis=1)
    R = (Rotation.from_rotvec(np.stack([0.05 * tt, 0.5 * np.sin(0.6 * tt), 0.0 * tt], axis=1))
         * Rotation.from_euler("x", -90, degrees=True)).as_matrix()
    w, h = 1280, 720
    if lens == "fisheye":
        f = 0.5 * w / np.radians(93.5)
        cam = Camera("pinhole-equi", w, h, np.array([f, f, (w - 1) / 2, (h - 1) / 2, 0, 0, 0, 0.0]))
    else:
        f = 900.0
        cam = Camera("pinhole-radtan", w, h, np.array([f, f, (w - 1) / 2, (h - 1) / 2, 0, 0, 0, 0, 0.0]))
    from evproc.kernels.camera import project

    uv = np.asarray(project(cam, np.einsum("nij,lj->nli", R, LEDS) + t[:, None])[0])
    # Visible LEDs: mostly 2, stretches of 3-4 (where per-window poses exist), 1 and none.
    n_vis = np.full(n, 2)
    n_vis[(np.arange(n) % 50) < 8] = 3
    n_vis[(np.arange(n) % 50) < 3] = 4
    n_vis[(np.arange(n) % 70) >= 64] = 1
    n_vis[(np.arange(n) % 97) >= 93] = 0
    rows = {k: np.zeros(n, dt) if dt.kind != "f" else np.full(n, np.nan) for k, dt in POSE_COLUMNS.items()}
    t_us = np.arange(n, dtype=np.int64) * STEP_US + STEP_US // 2
    rows.update(t_us=t_us, window_t0_us=t_us - STEP_US // 2, window_t1_us=t_us + STEP_US // 2)
    blobs = {k: [] for k in ("t_us", "x_px", "y_px", "area_px", "n_events", "led_id")}
    for k in range(n):
        ids = (np.arange(n_vis[k]) + k // 40) % 4
        for j in ids:
            # Each LED's blob keeps its size and (Poisson) brightness; the centroids are noisier
            # than the estimator's 0.01 px floor, so its variance-component rounds must find it.
            area, nev = 8 + 4 * j, rng.poisson(150 + 50 * j)
            sig = np.sqrt(0.3**2 + area / (4 * np.pi * nev))
            xy = uv[k, j] + sig * rng.normal(size=2)
            for key, val in zip(blobs, (t_us[k], xy[0], xy[1], area, nev, j)):
                blobs[key].append(val)
        if n_vis[k] >= 3:  # a per-window P3P/PnP pose: truth plus its typical error
            q = Rotation.from_rotvec(rng.normal(scale=0.01, size=3)) * Rotation.from_matrix(R[k])
            p = t[k] * (1 + 0.004 * rng.normal()) + 0.005 * rng.normal(size=3)
            rows["x_m"][k], rows["y_m"][k], rows["z_m"][k] = p
            rows["qx"][k], rows["qy"][k], rows["qz"][k], rows["qw"][k] = q.as_quat()
            rows["valid"][k] = True
            rows["n_leds"][k] = n_vis[k]
    blobs = {k: np.asarray(v) for k, v in blobs.items()}
    model = ConstellationModel(camera=cam, led_ids=np.arange(4), led_positions_m=LEDS, led_normals=LEDS,
                               led_freqs_hz=np.array([1000.0, 1500, 2200, 3100]))
    return t, R, rows, blobs, model, n_vis


# One padded size (128) for the whole flight and its segments: one compiled program per lens.
SETTINGS = batch.BatchEstimatorSettings(pad_windows=128, segment_s=1e6)


@pytest.mark.parametrize("lens", ["pinhole", "fisheye"])
def test_every_window_gets_an_accurate_pose_with_calibrated_sigma(rng, lens):
    n = 120
    t, R, rows, blobs, model, n_vis = _flight(rng, n, lens)
    out = estimate_batch(rows, blobs, model=model, step_us=STEP_US, settings=SETTINGS,
                         schedule=ScheduleSettings(n_workers=0))
    k = np.searchsorted(rows["t_us"], out["t_us"])
    # Coverage: every window from the first to the last LED (the blind stretches are shorter than
    # max_predict_s).
    assert len(k) == n
    err = np.stack([out["x_m"], out["y_m"], out["z_m"]], axis=1) - t[k]
    d_err = out["distance_m"] - np.linalg.norm(t[k], axis=1)
    # Issue 17's goal is 0.25 m over 1-20 m; this flight is 3-9 m (the fisheye's 390 px focal length
    # makes it 2.3x noisier than the 900 px pinhole).
    assert np.mean(np.abs(d_err)) < 0.1, np.mean(np.abs(d_err))
    assert np.median(np.linalg.norm(err[n_vis >= 3], axis=1)) < 0.1
    # The 1-sigma bounds hold 68 % of the per-axis errors if the model is right; the prior's
    # 4 m^2/s^3 exceed this flight's ~1 m/s^2 accelerations, so they are a little conservative.
    sigma = np.stack([out["sigma_x_m"], out["sigma_y_m"], out["sigma_z_m"]], axis=1)
    cover = np.mean(np.abs(err) <= sigma)
    assert 0.55 <= cover <= 0.9, cover
    np.testing.assert_array_equal((out["flags"] & FLAG_PRIOR_DOMINATED) > 0, n_vis < 2)
    np.testing.assert_array_equal((out["flags"] & FLAG_PREDICTED) > 0, n_vis == 0)
    # Predicted windows are less certain than the windows that see LEDs.
    assert np.median(out["sigma_distance_m"][n_vis == 0]) > np.median(out["sigma_distance_m"][n_vis >= 3])


def test_segmented_solve_equals_the_whole_flight_solve(rng):
    n = 120
    _, _, rows, blobs, model, _ = _flight(rng, n)
    prob = batch.build_problem(rows, blobs, model.led_ids, model.led_freqs_hz, SETTINGS)
    whole, n_seg = solve_flight(prob, camera=model.camera, points_m=LEDS, step_us=STEP_US, settings=SETTINGS)
    assert n_seg == 1
    # 50-window cores, 50-window halos: the white-jerk prior carries a state further than the
    # white-acceleration one (30-window halos sufficed for that; here they leave up to 0.59 sigma).
    # Both solves run to convergence: in the weakly observed final 2-LED stretch the default 30 LM
    # iterations leave the whole and the segmented solves up to 0.4 sigma apart.
    converged = replace(SETTINGS, solver=replace(SETTINGS.solver, max_iterations=200))
    whole, _ = solve_flight(prob, camera=model.camera, points_m=LEDS, step_us=STEP_US, settings=converged)
    seg = replace(converged, segment_s=1.0, halo_s=1.0)
    parts, n_seg = solve_flight(prob, camera=model.camera, points_m=LEDS, step_us=STEP_US, settings=seg,
                                schedule=ScheduleSettings(n_workers=0))
    assert n_seg == 3
    sigma = np.sqrt(np.einsum("nii->ni", whole["cov"][:, :3, :3]))
    diff = np.abs(parts["t"] - whole["t"])
    # Within the noise: each segment also calibrates its own pixel-noise factor (a few % apart).
    assert np.all(diff <= 0.25 * sigma), (diff / sigma).max()


def test_process_noise_is_estimated_within_its_bounds_only_when_asked(rng):
    n = 120
    _, _, rows, blobs, model, _ = _flight(rng, n)
    prob = batch.build_problem(rows, blobs, model.led_ids, model.led_freqs_hz, SETTINGS)

    def scale(**kw):
        out = batch.solve_segment(model.camera, LEDS, prob.t_us, prob.uv, prob.sigma_px, prob.along_px, prob.mask,
                                  prob.init, replace(SETTINGS, **kw))
        return np.asarray(out["process_scale"])

    np.testing.assert_array_equal(scale(), [1.0, 1.0])  # the default keeps the configured PSDs
    # This flight's accelerations (~1 m/s^2, ~0.2 rad/s^2, smooth) are far below the configured
    # 4 m^2/s^3 and 1 rad^2/s^3: the estimate lowers both PSDs, and stops at the bound.
    free = scale(process_factor_range=(1e-4, 100.0), calibration_rounds=6)
    assert np.all(free < 0.5) and np.all(free >= 1e-4), free
    np.testing.assert_allclose(scale(process_factor_range=(0.5, 2.0)), [0.5, 0.5])


def test_segments_tile_the_windows():
    b = batch.segments(10, 4, 2)
    assert b == [(0, 6, 0, 4), (2, 10, 4, 8), (6, 10, 8, 10)]
    with pytest.raises(Exception, match="core"):
        batch.segments(10, 0, 2)


def test_no_per_window_pose_gives_no_rows(rng):
    _, _, rows, blobs, model, _ = _flight(rng, 20)
    rows["valid"][:] = False
    out = estimate_batch(rows, blobs, model=model, step_us=STEP_US, settings=SETTINGS)
    assert len(out["t_us"]) == 0 and set(batch.SIGMA_COLUMNS) <= set(out)


def test_pixel_noise_grows_where_a_window_saw_the_led_part_of_the_time():
    """One LED moving 100 px per 20 ms window; the noise model of pipelines.batch's docstring."""
    n = 8
    t_us = np.arange(n, dtype=np.int64) * STEP_US + STEP_US // 2
    window_us = np.full(n, STEP_US)
    seen = np.array([0, 1, 2, 3, 4, 5, 6])  # window 7: the LED is hidden
    nev = np.array([1000, 2000, 1000, 500, 1000, 1000, 500])
    blobs = {"t_us": t_us[seen], "led_id": np.zeros(7, np.int64), "n_events": nev,
             "x_px": 100.0 * seen, "y_px": np.full(7, 50.0), "area_px": np.full(7, 30)}
    meas = batch.measurements(t_us, window_us, blobs, np.array([0]), np.array([1000.0]), SETTINGS)
    sigma, along, mask = meas.sigma_px, meas.along_px, meas.mask
    floor2 = SETTINGS.pixel_floor_px**2
    stat = np.sqrt(floor2 + 30 / (4 * np.pi * nev))
    np.testing.assert_array_equal(mask[:, 0], np.arange(n) < 7)
    np.testing.assert_allclose(sigma[[0, 2, 4, 5], 0], stat[[0, 2, 4, 5]], rtol=1e-9)
    # Window 3: half the events within a run of detections is a dimmer LED, not a moved centroid.
    np.testing.assert_allclose(sigma[3, 0], stat[3], rtol=1e-9)
    # Window 6, the last before the LED vanishes: seen half the window, so its centroid is a
    # quarter of the window's 100 px motion off the centre's, in an unknown direction.
    np.testing.assert_allclose(sigma[6, 0], np.sqrt(stat[6] ** 2 + 0.5 * 25.0**2), rtol=1e-9)
    # Window 1: twice the LED's usual events, half of them foreign, up to the blob's radius away.
    np.testing.assert_allclose(sigma[1, 0], np.sqrt(stat[1] ** 2 + 0.5 * (0.5 * np.sqrt(30 / np.pi)) ** 2), rtol=1e-9)
    # Along the motion (+x, 5000 px/s): the mean event time of a 1000 Hz LED is off the window
    # centre by U(-0.5, 0.5) ms, so the centroid by 5000 px/s * 1 ms / sqrt(12) rms along x.
    np.testing.assert_allclose(along[:7, 0], np.tile([5000.0 * 1e-3 / np.sqrt(12.0), 0.0], (7, 1)), rtol=1e-9)
    np.testing.assert_array_equal(along[7], 0.0)


def test_initial_poses_keep_the_majority_branch_of_p3p_roots(rng):
    """Wrong P3P roots (a tenth of the distance) that come in runs, locally the majority, are dropped."""
    n = 60
    t, R, rows, blobs, model, _ = _flight(rng, n)
    rows["valid"][:] = True
    rows["x_m"][:], rows["y_m"][:], rows["z_m"][:] = t.T
    rows["qx"][:], rows["qy"][:], rows["qz"][:], rows["qw"][:] = Rotation.from_matrix(R).as_quat().T
    k = np.arange(n)
    wrong = (k >= 30) & ((k - 30) % 8 < 5)  # the second half: 5 wrong roots, then 3 right, ...
    for c in ("x_m", "y_m", "z_m"):
        rows[c][wrong] *= 0.1
    init = batch.initial_states(rows["t_us"], rows, SETTINGS)
    np.testing.assert_allclose(init.t, t, atol=0.05)


def test_a_blob_of_two_merged_leds_is_explained_as_both(rng):
    """A stretch where LED 3's light merges into LED 2's blob: no blob of LED 3, LED 2's centroid
    a quarter of the way towards it, the blob's tone coherence (snr / n) down to (1 - 1/4)^2 of
    LED 2's own. The second solve finds the pair (partner, share from the coherence) and the poses
    there come within twice the error of the same flight with both blobs apart; without it they do not."""
    n = 150
    t, R, rows, blobs, model, n_vis = _flight(rng, n)
    from evproc.kernels.camera import project

    uv = np.asarray(project(model.camera, np.einsum("nij,lj->nli", R, LEDS) + t[:, None])[0])
    k = np.searchsorted(rows["t_us"], blobs["t_us"])
    stretch = (k >= 108) & (k < 120)  # windows showing LEDs 2 and 3 only
    assert np.all(np.isin(blobs["led_id"][stretch], [2, 3]))
    share = 0.25
    coherence = 0.6 * (1 + 0.02 * rng.normal(size=k.size))
    blobs["snr"] = coherence * blobs["n_events"]
    apart = {c: v.copy() for c, v in blobs.items()}  # the same flight with both LEDs' blobs apart
    two = stretch & (blobs["led_id"] == 2)
    sep = uv[k[two], 3] - uv[k[two], 2]
    blobs["x_px"][two] += share * sep[:, 0]
    blobs["y_px"][two] += share * sep[:, 1]
    # The component spans both images; its events are both LEDs', its coherence LED 2's share squared.
    blobs["area_px"][two] = np.ceil(np.pi * np.sum(sep**2, axis=1)).astype(blobs["area_px"].dtype)
    blobs["n_events"][two] = np.round(blobs["n_events"][two] / (1 - share)).astype(blobs["n_events"].dtype)
    blobs["snr"][two] = 0.6 * (1 - share) ** 2 * blobs["n_events"][two]
    blobs = {c: v[~(stretch & (blobs["led_id"] == 3))] for c, v in blobs.items()}
    err = {}
    for key, merged, data in (("apart", False, apart), (False, False, blobs), (True, True, blobs)):
        settings = replace(SETTINGS, merged_blobs=merged)
        out = estimate_batch(dict(rows), data, model=model, step_us=STEP_US, settings=settings)
        at = np.isin(out["t_us"], rows["t_us"][108:120])
        est = np.stack([out["x_m"], out["y_m"], out["z_m"]], axis=1)[at]
        err[key] = np.median(np.linalg.norm(est - t[108:120], axis=1))
    prob = batch.build_problem(rows, blobs, model.led_ids, model.led_freqs_hz, SETTINGS)
    sol, _ = solve_flight(prob, camera=model.camera, points_m=LEDS, step_us=STEP_US, settings=SETTINGS)
    again = batch_merged.with_merged_blobs(prob, rows, blobs, model.led_ids, model.led_freqs_hz,
                                           batch_merged.predicted_images(model.camera, LEDS, sol), SETTINGS)
    assert np.all(again.partner[108:120, 2] == 3)
    np.testing.assert_allclose(again.share[108:120, 2], share, atol=0.03)
    assert np.all(again.partner[:100] == np.arange(4))  # blobs seen apart stay single
    # One blob for two LEDs carries less than two blobs apart: 1.5x their error here, 8x without the pair.
    assert err[True] < 2 * err["apart"] and err[False] > 3 * err[True], err


def test_the_share_reference_leaves_out_the_leds_own_merged_blobs(rng):
    """A run of 80 merged blobs (share 0.25: coherence (1 - 0.25)^2 of the LED's own, which varies
    by 5 %) is 40 % of the +-100-detection median around it: that median falls and the share comes
    out low. Left out (the blobs a first round found merged), the share is right."""
    m = 300
    coherence = 0.6 * (1 + 0.05 * rng.normal(size=m))
    run = np.zeros(m, bool)
    run[120:200] = True
    coherence[run] *= (1 - 0.25) ** 2
    old, _, _ = batch_merged._merged_share(coherence, 100)
    new, _, _ = batch_merged._merged_share(coherence, 100, exclude=run)
    assert np.median(old[run]) < 0.25 - 0.015
    np.testing.assert_allclose(np.median(new[run]), 0.25, atol=0.007)


def test_the_shares_of_a_merged_run_carry_their_ar1_correlation(rng):
    """The LED's own coherence departs from its median as an AR(1) series (phi 0.8): the shares of
    a run of m merged blobs share that error, so the variance the solve takes is the single share's
    times f = (1 / m) sum_(i, j) phi^|i - j| (the variance of their mean over that of m white ones),
    and outside merged runs nothing changes."""
    phi, m = 0.8, 30
    i = np.arange(m)
    f_exact = np.sum(phi ** np.abs(i[:, None] - i[None, :])) / m
    run = np.zeros(50, bool)
    run[10:10 + m] = True
    f = batch_merged._ar1_run_factor(run, phi)
    np.testing.assert_allclose(f[run], f_exact, rtol=1e-12)
    np.testing.assert_array_equal(f[~run], 1.0)
    n = 4000
    d = np.zeros(n)
    e = rng.normal(scale=0.03 * np.sqrt(1 - phi**2), size=n)
    for k in range(1, n):
        d[k] = phi * d[k - 1] + e[k]
    coherence = 0.6 * (1 + d)
    ex = np.zeros(n, bool)
    ex[2000:2000 + m] = True
    _, sd, sd_solve = batch_merged._merged_share(coherence, 100, exclude=ex)
    np.testing.assert_allclose(np.median(sd_solve[ex] / sd[ex]), np.sqrt(f_exact), rtol=0.1)
    np.testing.assert_array_equal(sd_solve[~ex], sd[~ex])


def test_a_neighbour_whose_identity_sits_on_its_reflection_is_taken_as_merged():
    """LED 1's light merged into LED 0's blob (share 0.25 of a 3 px separation), while LED 1's
    identity went to its ground reflection 105 px below: with ``off_image_free`` that blob, far from
    LED 1's image, is not LED 1's own, so LED 1 is LED 0's partner; without it LED 0 stays single."""
    pred = np.array([[[100.0, 100.0], [103.0, 100.0]]])
    uv = np.array([[[100.75, 100.0], [103.0, 205.0]]])
    area, mask = np.array([[30.0, 12.0]]), np.ones((1, 2), bool)
    share, foreign = np.array([[0.25, 0.0]]), np.array([[True, False]])
    partner, sep = batch_merged._merged_neighbours(uv, area, mask, pred, share, foreign, off_image_free=True)
    np.testing.assert_array_equal(partner, [[1, 1]])
    np.testing.assert_allclose(sep[0, 0], [3.0, 0.0])
    partner, _ = batch_merged._merged_neighbours(uv, area, mask, pred, share, foreign)
    np.testing.assert_array_equal(partner, [[0, 1]])
