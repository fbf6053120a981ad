"""The detection program against the per-event composition it replaced (sorted pixel periods, the
per-event tone bank, blob_frequency on its own binned signal), on LED-dense and noise-dense windows:
integer and centroid outputs identical, coherence and snr within float64 rounding (1e-12 relative)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evproc.kernels._static import bucket_size, pad_events
from evproc.kernels.components import component_stats, label_pixels
from evproc.kernels.counting import count_windows, event_slots
from evproc.kernels.frequency import blob_frequency, pixel_frequency, tone_bank
from evproc.pipelines import constellation as pipe
from evproc.pipelines.settings import ConstellationSettings
from simdata import simulated


def per_event_detection(chunk, led_f, st):
    """One window through each kernel's per-event path, composed as the detection program was."""
    w, h, P, M = st.count.width, st.count.height, st.count.max_pixels, st.label.max_components
    counts = count_windows(chunk, st.count)
    slot = event_slots(chunk, counts.pixel_ids, w, h)
    pix_f = pixel_frequency(chunk, slot, st.interval, max_pixels=P)[0]
    keep = counts.valid & jnp.any(jnp.abs(pix_f[:, None] - led_f) <= st.band_tolerance * led_f, axis=-1)
    lab = label_pixels(counts.pixel_ids, keep, w, h, st.label)
    stats = component_stats(counts.pixel_ids, lab.labels, counts.both[0], w, h, M, jnp.float64)
    seg = jnp.where(slot < P, lab.labels[jnp.minimum(slot, P - 1)], 0)
    best, coherence, snr = tone_bank(chunk, seg, led_f, M)
    spec = blob_frequency(chunk, seg, st.spectrum)
    return {"n": jnp.minimum(lab.n_components, M), "xy": stats.weighted_centroid_xy, "area_px": stats.area_px,
            "n_events": spec.n_events, "freq_hz": spec.freq_hz, "best": best,
            "coherence": coherence[jnp.arange(M), best], "snr": snr[jnp.arange(M), best]}


@pytest.fixture(scope="module", params=[("octo", {"range_m": 4.0}), ("uvdar", {"rate_scale": 20.0})],
                ids=["led-dense", "noise-dense"])
def windows(request, tmp_path_factory):
    from evproc.calib import load_camera
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    scene, over = request.param
    folder = simulated(tmp_path_factory.mktemp("sim"), scene, 0.12, **over)
    store = open_store(folder / "recording.zarr")
    camera = load_camera(folder / "camchain.yaml", expect_width=store.width, expect_height=store.height)
    model = pipe.model_from_marker(camera, load_marker(folder / "marker.yaml"))
    s = ConstellationSettings()
    t0 = (store.t_first_us // 20_000) * 20_000 + 20_000
    out = []
    for k in range(3):
        ev = store.read_window(t0 + k * 20_000, t0 + (k + 1) * 20_000)
        kept, cap = pipe._plan(ev, s, camera.width, camera.height, True)
        size = bucket_size(len(kept), min_size=s.min_bucket_events)
        out.append((pad_events(kept.t - t0 - k * 20_000, kept.x, kept.y, kept.p, size=size),
                    pipe._stages(s, model, cap)))
    return out, jnp.asarray(model.led_freqs_hz)


def _program_and_reference(chunk, led_f, st):
    """(program's row, reference, n blobs) of one window, its blob count, centroids, areas, events,
    dominant frequencies and best LEDs asserted identical (coherence and snr left to the caller)."""
    want = jax.device_get(per_event_detection(jax.tree.map(jnp.asarray, chunk), led_f, st))
    got = jax.device_get(pipe._detect_batch(jax.tree.map(lambda a: np.asarray(a)[None], chunk), led_f, st=st))
    n = int(want["n"])
    assert int(got["n"][0]) == n and n >= 3
    for name in ("xy", "area_px", "n_events", "freq_hz", "best"):
        np.testing.assert_array_equal(got[name][0][:n], want[name][:n], err_msg=name)
    return got, want, n


def test_detection_program_matches_per_event_composition(windows):
    wins, led_f = windows
    n_identified = 0
    for chunk, st in wins:
        got, want, n = _program_and_reference(chunk, led_f, st)
        for name in ("coherence", "snr"):
            np.testing.assert_allclose(got[name][0][:n], want[name][:n], rtol=1e-12, atol=0, err_msg=name)
        n_identified += int(np.sum(want["coherence"][:n] >= 0.15))
    assert n_identified >= 6  # the comparison covers identified blobs, not only empty rows


def test_blob_stage_takes_per_event_kernels_past_the_span(windows):
    """A blob event outside the spectrum's span: the stage's per-event branch, same result as the
    dense one on the events inside (blob_frequency ignores the outside event, tone_bank counts it)."""
    wins, led_f = windows
    chunk, st = wins[0]
    t = np.asarray(chunk.t_rel).copy()
    seg = np.asarray(jax.device_get(_segments(chunk, led_f, st)))
    inside = pipe._blob_frequencies(jax.tree.map(jnp.asarray, chunk), jnp.asarray(seg), led_f, st)
    last = int(np.flatnonzero(seg > 0)[-1])
    t[last] = st.spectrum.n_bins * st.spectrum.bin_us + 7
    moved = dataclasses.replace(chunk, t_rel=t)
    got = pipe._blob_frequencies(jax.tree.map(jnp.asarray, moved), jnp.asarray(seg), led_f, st)
    tb = tone_bank(jax.tree.map(jnp.asarray, moved), jnp.asarray(seg), led_f, st.label.max_components)
    best = np.asarray(tb[0])
    np.testing.assert_array_equal(np.asarray(got[0]), best)
    np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(tb[1])[np.arange(best.size), best])
    np.testing.assert_array_equal(np.asarray(got[4]), np.asarray(inside[4]) - np.eye(best.size, dtype=int)[seg[last] - 1])


def _segments(chunk, led_f, st):
    w, h, P = st.count.width, st.count.height, st.count.max_pixels
    c = jax.tree.map(jnp.asarray, chunk)
    counts = count_windows(c, st.count)
    slot = event_slots(c, counts.pixel_ids, w, h)
    pix_f = pixel_frequency(c, slot, st.interval, max_pixels=P)[0]
    keep = counts.valid & jnp.any(jnp.abs(pix_f[:, None] - led_f) <= st.band_tolerance * led_f, axis=-1)
    lab = label_pixels(counts.pixel_ids, keep, w, h, st.label)
    return jnp.where(slot < P, lab.labels[jnp.minimum(slot, P - 1)], 0)


def test_detection_program_with_events_past_the_window(windows):
    """Events past the window (detect_blobs given a longer slice): the program looks their slots up
    and sorts their periods, as the per-event composition does; same outputs."""
    wins, led_f = windows
    chunk, st = wins[1]
    t = np.asarray(chunk.t_rel).copy()
    real = np.flatnonzero(np.asarray(chunk.valid))
    t[real[-200:]] += st.count.span_us  # a pixel's late events, past the counting's span
    got, want, n = _program_and_reference(dataclasses.replace(chunk, t_rel=t), led_f, st)
    np.testing.assert_array_equal(got["coherence"][0][:n], want["coherence"][:n])
