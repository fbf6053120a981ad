"""The far ring's dot radius from the band's shortest runs (ring_dot.band_dot_radius), not the tip walk alone."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from evproc.pipelines.ring_pose import band_dot_radius, corrected_tips, tip_walk, walk_supported
from evproc.pipelines.settings import RingSettings

# Three windows of the steep view at 20 m (bench/ring_e2e.py, 3 s, `frame_runs: true`): the ring's moved
# pixels "x y events" (the detection's pixels_xy and pixel_events), its extreme pixels (left, right) and
# the true leftmost and rightmost u of its 96 LED centres' image (gt_camera.tum's pose, projected), px.
# The walk leaves 0.0-1.3 px of the ~2.2 px dot at their tips: the span 20-22 % long (the range short).
WINDOWS = {
    "seed3_w13": ((425, 329), (447, 328), 426.573, 444.958, """
        438 326 7 439 326 14 440 326 13 441 326 14 442 326 19 443 326 15 444 326 16 428 327 8 429 327 21 430
        327 28 431 327 33 432 327 38 433 327 46 434 327 53 435 327 58 436 327 58 437 327 70 438 327 79 439 327
        83 440 327 74 441 327 84 442 327 102 443 327 142 444 327 217 445 327 185 446 327 74 426 328 72 427 328
        157 428 328 158 429 328 134 430 328 111 431 328 107 432 328 106 433 328 97 434 328 101 435 328 95 436
        328 91 437 328 95 438 328 98 439 328 119 440 328 159 441 328 195 442 328 238 443 328 339 444 328 425
        445 328 338 446 328 135 447 328 16 425 329 47 426 329 221 427 329 362 428 329 350 429 329 257 430 329
        214 431 329 196 432 329 165 433 329 116 434 329 75 435 329 59 436 329 56 437 329 54 438 329 67 439 329
        103 440 329 146 441 329 163 442 329 191 443 329 241 444 329 328 445 329 245 446 329 106 447 329 9 425
        330 46 426 330 218 427 330 332 428 330 305 429 330 217 430 330 163 431 330 142 432 330 97 433 330 49
        434 330 22 438 330 12 439 330 36 440 330 66 441 330 82 442 330 78 443 330 73 444 330 75 445 330 64 446
        330 10 426 331 62 427 331 131 428 331 105 429 331 76 430 331 67 431 331 55 432 331 37 433 331 18 439
        331 7 440 331 15 441 331 11 435 334 16 436 334 9
        """),
    "seed3_w25": ((376, 332), (398, 332), 378.006, 395.826, """
        379 330 11 380 330 21 381 330 26 382 330 27 383 330 28 384 330 29 385 330 26 386 330 27 387 330 29 388
        330 27 389 330 28 390 330 28 391 330 28 392 330 29 393 330 30 394 330 34 395 330 23 377 331 64 378 331
        196 379 331 211 380 331 165 381 331 133 382 331 121 383 331 112 384 331 93 385 331 89 386 331 92 387
        331 88 388 331 80 389 331 93 390 331 103 391 331 115 392 331 130 393 331 154 394 331 213 395 331 263
        396 331 193 397 331 64 376 332 15 377 332 152 378 332 344 379 332 379 380 332 312 381 332 249 382 332
        215 383 332 175 384 332 130 385 332 110 386 332 101 387 332 83 388 332 84 389 332 105 390 332 147 391
        332 179 392 332 213 393 332 252 394 332 360 395 332 418 396 332 305 397 332 120 398 332 11 377 333 104
        378 333 234 379 333 284 380 333 231 381 333 176 382 333 155 383 333 112 384 333 69 385 333 36 386 333
        26 387 333 28 388 333 28 389 333 42 390 333 81 391 333 124 392 333 144 393 333 166 394 333 224 395 333
        292 396 333 207 397 333 65 378 334 23 379 334 46 380 334 48 381 334 40 382 334 39 383 334 31 384 334
        15 390 334 14 391 334 29 392 334 31 393 334 36 394 334 30 395 334 24 396 334 13
        """),
    "seed5_w23": ((385, 331), (407, 332), 386.725, 404.571, """
        388 330 25 389 330 32 390 330 31 391 330 29 392 330 31 393 330 30 394 330 27 395 330 33 396 330 30 397
        330 28 398 330 36 399 330 40 400 330 42 401 330 37 402 330 40 403 330 45 404 330 56 405 330 32 385 331
        8 386 331 111 387 331 229 388 331 209 389 331 173 390 331 148 391 331 140 392 331 119 393 331 99 394
        331 91 395 331 102 396 331 90 397 331 81 398 331 92 399 331 116 400 331 137 401 331 160 402 331 200
        403 331 304 404 331 329 405 331 194 406 331 48 385 332 36 386 332 232 387 332 385 388 332 399 389 332
        320 390 332 251 391 332 227 392 332 168 393 332 115 394 332 88 395 332 72 396 332 79 397 332 76 398
        332 105 399 332 136 400 332 182 401 332 210 402 332 260 403 332 380 404 332 393 405 332 251 406 332 68
        407 332 8 385 333 19 386 333 140 387 333 249 388 333 244 389 333 180 390 333 147 391 333 123 392 333
        90 393 333 51 394 333 28 395 333 20 396 333 20 397 333 20 398 333 37 399 333 67 400 333 99 401 333 122
        402 333 136 403 333 184 404 333 190 405 333 118 406 333 21 387 334 30 388 334 41 389 334 31 390 334 30
        391 334 29 392 334 23 393 334 9 399 334 11 400 334 20 401 334 16 402 334 12
        """),
}


def _window(key):
    left, right, true_left, true_right, text = WINDOWS[key]
    v = np.array(text.split(), np.float64).reshape(-1, 3)
    det = SimpleNamespace(pixels_xy=v[:, :2], pixel_events=v[:, 2], left=np.array(left, np.float64),
                          right=np.array(right, np.float64))
    return det, true_right - true_left


@pytest.mark.parametrize("key", ["seed3_w25", "seed5_w23"])
def test_far_ring_tips_from_the_bands_dot_radius(key):
    # Where the near branch shows alone (the airframe hides the far one behind the centre) the band's
    # shortest runs are 2 r: the span within 8 % (1.2 px of 18); the walk alone leaves it > 15 % long.
    det, span = _window(key)
    assert 1.7 <= band_dot_radius(det.pixels_xy) <= 2.8
    u_left, u_right = corrected_tips(det, tip_walk(det, band=True))
    assert abs((u_right - u_left) / span - 1) < 0.08
    u_left, u_right = corrected_tips(det, tip_walk(det, band=False))
    assert (u_right - u_left) / span - 1 > 0.15


def test_the_bands_dot_radius_keeps_the_tips_for_the_auto_switch():
    # Seed 3's window 13: rho 0.84 px against the walk's 0.32 px took the band's mid-line ellipse (range
    # 24 % long); with the band's dot radius (1.1 px: a stray 2-pixel blob below the band is its shortest
    # run) the walk is supported and the tips give the key points.
    det, _ = _window("seed3_w13")
    assert not walk_supported(det, tip_walk(det, band=False))
    assert walk_supported(det, tip_walk(det, band=True))
    assert RingSettings().dot_radius_band  # on by default (settings.py)


@pytest.mark.parametrize("elevation_deg, dot_px, roll_deg", [(3.0, 4.0, 0.0), (4.0, 6.0, 0.0), (3.0, 4.0, 15.0)])
def test_merged_branches_do_not_inflate_the_bands_dot_radius(elevation_deg, dot_px, roll_deg):
    # A near ring a few degrees from edge-on with nothing hiding its far branch: the branches merge in
    # every column, the shortest runs are 2 (r + s) long (the 10 % quantile alone: 5.0, 7.75 and 6.0 px);
    # with the branches' separation taken off the radius is the dot's (4.3, 6.5, 4.7 px: a run through a
    # dot's centre holds 2 r + 1 pixels), also with the ring turned in the image.
    from test_ring_motion import _dotted_band

    xy, _, _ = _dotted_band(np.array([0.3, 0.0, 4.0]), np.radians(elevation_deg), dot_px,
                            roll_rad=np.radians(roll_deg))
    assert dot_px - 0.75 <= band_dot_radius(xy) <= dot_px + 0.75
