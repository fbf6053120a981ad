"""Measure the event-store codec choices (docs/store.md) on LED-like synthetic events.

Prints, for each candidate codec chain per column, the compression ratio and the encode and
decode throughput (M events per CPU-second, all threads) and the size relative to the first
candidate, measured in the same run.
Usage: python bench/store_layout.py [--events N] [--rate-mev-s R]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from zarr.codecs import BloscCodec, Delta
from zarr.core.buffer import default_buffer_prototype
from zarr.core.array_spec import ArrayConfig, ArraySpec
from zarr.core.dtype import parse_dtype

warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr version 3")


def led_like_events(rng: np.random.Generator, n: int, rate_ev_s: float, width=1280, height=720):
    """Events at ``rate_ev_s`` where most come in bursts at a few hundred LED pixels (as EVK4 LED scenes)."""
    mean_dt_us = 1e6 / rate_ev_s
    # Bursts: a blinking LED edge fires many pixels within the same microsecond.
    burst = rng.geometric(1 / 12, n)
    t = np.cumsum(np.where(rng.random(n) < 1 / burst.mean(), rng.poisson(mean_dt_us * burst.mean(), n), 0))
    centres = rng.integers(0, [width, height], (300, 2))
    which = rng.integers(0, 300, n)
    x = np.clip(centres[which, 0] + rng.integers(-6, 7, n), 0, width - 1).astype(np.uint16)
    y = np.clip(centres[which, 1] + rng.integers(-6, 7, n), 0, height - 1).astype(np.uint16)
    # Polarity alternates with the LED edge (4 kHz blink) but noise flips a quarter of the events.
    p = (((t // 125) % 2) ^ (rng.random(n) < 0.25)).astype(np.uint8)
    return {"t": t.astype(np.int64), "x": x, "y": y, "p": p}


def chain_bytes(data: np.ndarray, filters, compressor) -> tuple[int, float, float]:
    """(compressed bytes, encode s, decode s) of ``data`` through filters + blosc."""
    import asyncio

    spec = ArraySpec(shape=data.shape, dtype=parse_dtype(data.dtype, zarr_format=3), fill_value=0,
                     config=ArrayConfig.from_dict({}), prototype=default_buffer_prototype())
    from zarr.codecs import BytesCodec
    from zarr.core.codec_pipeline import BatchedCodecPipeline

    # typesize as zarr sets it for a real array (it evolves the codec from the array's dtype).
    compressor = compressor.evolve_from_array_spec(spec)
    pipe = BatchedCodecPipeline.from_codecs([*filters, BytesCodec(), compressor])
    nd = default_buffer_prototype().nd_buffer.from_numpy_array(data)

    async def run():
        t0 = time.process_time()
        (enc,) = await pipe.encode([(nd, spec)])
        t1 = time.process_time()
        (dec,) = await pipe.decode([(enc, spec)])
        t2 = time.process_time()
        assert np.array_equal(dec.as_numpy_array(), data)
        return len(enc.as_numpy_array()), t1 - t0, t2 - t1

    return asyncio.run(run())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=2**21, help="events per chunk measured")
    ap.add_argument("--rate-mev-s", type=float, default=17.0, help="event rate, M events/s")
    args = ap.parse_args()
    ev = led_like_events(np.random.default_rng(1), args.events, args.rate_mev_s * 1e6)
    n = args.events
    for col in ("t", "x", "y", "p"):
        data = ev[col]
        cands = {
            "zstd3+shuffle": ([], BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")),
            "zstd1+shuffle": ([], BloscCodec(cname="zstd", clevel=1, shuffle="shuffle")),
            "zstd1+bitshuffle": ([], BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle")),
            "zstd3+bitshuffle": ([], BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")),
            "zstd5+bitshuffle": ([], BloscCodec(cname="zstd", clevel=5, shuffle="bitshuffle")),
            "lz4+shuffle": ([], BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")),
            "lz4+bitshuffle": ([], BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle")),
        }
        if col == "t":
            cands["delta+lz4+shuffle"] = ([Delta(dtype="int64")], BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"))
            cands["delta+zstd3+shuffle"] = ([Delta(dtype="int64")], BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"))
            cands["delta+zstd3+bitshuffle"] = ([Delta(dtype="int64")], BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle"))
        ref = None
        for name, (filters, comp) in cands.items():
            size, enc_s, dec_s = min((chain_bytes(data, filters, comp) for _ in range(3)), key=lambda r: r[1])
            ref = ref or size
            print(f"{col} {name:24s} ratio {data.nbytes / size:6.2f}  B/event {size / n:6.3f}  "
                  f"enc {n / enc_s / 1e6:7.1f} Mev/CPU-s  dec {n / dec_s / 1e6:7.1f} Mev/CPU-s  size/first {size / ref:5.2f}")


if __name__ == "__main__":
    main()
