"""EVT 3.0 decode and decode+store throughput, next to expelliarmus and evlib on the same file.

Generates (once, cached in bench/_data/) an LED-like EVT 3.0 recording with our Evt3Writer: a few
LEDs blinking at kHz rates, each edge firing a disc of pixels row by row, so many events share a
timestamp and x-runs become VECT_12/VECT_8 words; plus sparse background noise; long enough to
cross the 24-bit time wrap. Then, each in its own child process (so peak RSS is per measurement,
read with os.wait4): our decoder in-process with the page cache warm and cold, expelliarmus and
evlib the same way, `evproc.ingest.ingest` in-process (timed without interpreter start-up) with
zarr's array writes and with direct chunk writes (StoreSettings.chunk_writes), and `evproc ingest`
as a whole process (its rate divides the events its store records), also on a 2-event file, whose
cost (start-up: imports, numba's cache) is then taken off to give the whole process's rate past
start-up. Prints a table and ratios; the
'CPU s/100M' column (all threads of the process) is the figure that holds under load.

``--bag`` adds the ROS bag rows: the same file's EVT 3.0 payload cut into
``event_camera_msgs/EventPacket`` messages of ``--packet-bytes`` (written once with rosbags' mcap
writer, cached), decoded through rosbags and ingested, each next to the RAW file's own row.

Usage: python bench/ingest.py [--events N] [--no-evlib] [--no-cold] [--repeats R] [--file RAW]
                              [--bag [--packet-bytes B]]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parent / "_data"


@dataclass(frozen=True)
class SceneSettings:
    """The synthetic LED scene."""

    width: int = 1280
    """Sensor width, px (EVK4 / IMX636)."""
    height: int = 720
    """Sensor height, px."""
    n_leds: int = 6
    """Blinking LEDs in view."""
    freq_hz: tuple[float, ...] = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 4000.0)
    """Blink frequency per LED, Hz (each period has an ON and an OFF edge)."""
    radius_px: int = 7
    """Radius of the pixel disc an LED edge fires, px."""
    fire_prob: float = 0.9
    """Probability that a disc pixel fires on an edge."""
    row_step_us: int = 1
    """Readout delay between consecutive rows of a disc, us."""
    noise_ev_s: float = 300_000.0
    """Background noise event rate, events/s."""
    window_us: int = 250_000
    """Time generated (and written) per batch, us."""


def _disc(radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    dy, dx = np.mgrid[-radius_px : radius_px + 1, -radius_px : radius_px + 1]
    inside = dx**2 + dy**2 <= radius_px**2
    return dy[inside], dx[inside]


def _window_events(rng, scene: SceneSettings, t0_us: int, t1_us: int, centres, phases):
    """Events of LED edges in [t0, t1) (possibly spilling past t1) and noise in [t0, t1)."""
    dy, dx = _disc(scene.radius_px)
    parts = []
    for led in range(scene.n_leds):
        half_us = 0.5e6 / scene.freq_hz[led]
        k0 = int(np.ceil((t0_us - phases[led]) / half_us))
        k1 = int(np.ceil((t1_us - phases[led]) / half_us))
        k = np.arange(max(k0, 0), max(k1, 0))
        if k.size == 0:
            continue
        edge_t = (phases[led] + k * half_us).astype(np.int64)
        # The UAV moves: the LED image drifts slowly across the sensor.
        cx = centres[led, 0] + 80 * np.sin(2 * np.pi * edge_t / 7e6 + led)
        cy = centres[led, 1] + 40 * np.cos(2 * np.pi * edge_t / 5e6 + led)
        row_jitter = rng.integers(0, 3, (k.size, 2 * scene.radius_px + 1))
        t = edge_t[:, None] + (dy[None, :] + scene.radius_px) * scene.row_step_us
        t = t + np.take_along_axis(row_jitter, np.broadcast_to(dy + scene.radius_px, t.shape), axis=1)
        x = np.rint(cx)[:, None].astype(np.int64) + dx[None, :]
        y = np.rint(cy)[:, None].astype(np.int64) + dy[None, :]
        p = np.broadcast_to((k % 2 == 0)[:, None], t.shape)
        keep = (rng.random(t.shape) < scene.fire_prob) & (x >= 0) & (x < scene.width) & (y >= 0) & (y < scene.height)
        parts.append((t[keep], x[keep], y[keep], p[keep]))
    n_noise = rng.poisson(scene.noise_ev_s * (t1_us - t0_us) * 1e-6)
    parts.append((
        rng.integers(t0_us, t1_us, n_noise),
        rng.integers(0, scene.width, n_noise),
        rng.integers(0, scene.height, n_noise),
        rng.integers(0, 2, n_noise).astype(bool),
    ))
    t, x, y, p = (np.concatenate([part[i] for part in parts]) for i in range(4))
    order = np.argsort(t, kind="stable")
    return t[order], x[order], y[order], p[order]


def generate(path: Path, n_events: int, seed: int, scene: SceneSettings) -> None:
    """Write an LED-like EVT 3.0 file of ``n_events`` events with our writer, in bounded memory."""
    from evproc.events import Events
    from evproc.io.evt3_writer import Evt3Writer

    rng = np.random.default_rng(seed)
    margin = 100 + scene.radius_px
    centres = rng.integers([margin, margin], [scene.width - margin, scene.height - margin], (scene.n_leds, 2))
    phases = rng.uniform(0, 250, scene.n_leds)
    tmp = path.with_suffix(".partial")
    written = 0
    t0 = 1_000_000
    carry = (np.empty(0, np.int64),) * 4
    with Evt3Writer(tmp, width=scene.width, height=scene.height, header={"serial_number": "bench"}) as writer:
        while written < n_events:
            t1 = t0 + scene.window_us
            new = _window_events(rng, scene, t0, t1, centres, phases)
            t, x, y, p = (np.concatenate([c, n]) for c, n in zip(carry, new))
            order = np.argsort(t, kind="stable")
            t, x, y, p = t[order], x[order], y[order], p[order]
            now = int(np.searchsorted(t, t1))  # edges spill past t1: keep them for the next window
            now = min(now, n_events - written)
            carry = (t[now:], x[now:], y[now:], p[now:])
            # No EXT_TRIGGER words: expelliarmus rejects them ("event type not recognised: 0xa").
            writer.write(Events.from_arrays(t[:now], x[:now], y[:now], p[:now]))
            written += now
            t0 = t1
    tmp.rename(path)


# -- measurements, each in a child process -----------------------------------------------------------


def _warm_kernel() -> None:
    """Load the cached numba kernel before timing, on a tiny file."""
    from evproc.events import Events
    from evproc.io.evt3 import Evt3Reader
    from evproc.io.evt3_writer import Evt3Writer

    warm = Path(tempfile.mkdtemp()) / "warm.raw"
    with Evt3Writer(warm, width=64, height=64) as w:
        w.write(Events.from_arrays([1, 2], [1, 2], [1, 2], [0, 1]))
    with Evt3Reader(warm) as r:
        for _ in r.chunks():
            pass
    shutil.rmtree(warm.parent)


def _decode_ours(path: str, threads: int = 1) -> dict:
    """Our reader in-process with ``ReaderSettings(decode_threads=threads)``."""
    from evproc.io.base import ReaderSettings
    from evproc.io.evt3 import Evt3Reader

    _warm_kernel()
    n = 0
    t_last = -1
    start, cpu = time.perf_counter(), time.process_time()
    with Evt3Reader(path, ReaderSettings(decode_threads=threads)) as reader:
        for events, _ in reader.chunks():
            n += len(events)
            if len(events):
                t_last = int(events.t[-1])
    return {"events": n, "seconds": time.perf_counter() - start, "cpu_s": time.process_time() - cpu,
            "t_last_us": t_last}


def _decode_expelliarmus(path: str) -> dict:
    from expelliarmus import Wizard

    wizard = Wizard(encoding="evt3", fpath=path, chunk_size=1 << 22)
    n = 0
    t_last = -1
    start, cpu = time.perf_counter(), time.process_time()
    for arr in wizard.read_chunk():
        n += len(arr)
        if len(arr):
            t_last = int(arr["t"][-1])
    return {"events": n, "seconds": time.perf_counter() - start, "cpu_s": time.process_time() - cpu,
            "t_last_us": t_last}


def _decode_evlib(path: str) -> dict:
    import evlib

    start, cpu = time.perf_counter(), time.process_time()
    frame = evlib.load_events(path).collect()
    seconds, cpu_s = time.perf_counter() - start, time.process_time() - cpu
    return {"events": frame.height, "seconds": seconds, "cpu_s": cpu_s, "t_last_us": int(frame["t"].cast(int)[-1])}


def _ingest(path: str) -> dict:
    """`evproc ingest` as a whole process, spawned from this small worker so that the peak RSS
    its wait4 record reports is the ingest's own (a child inherits its parent's high-water mark)."""
    exe = shutil.which("evproc") or "evproc"
    store = DATA_DIR / "bench_ingest.zarr"
    _, wall, rss_kib, status, cpu_s = run_child([exe, "ingest", path, "-o", str(store), "--overwrite",
                                                 "--no-progress"])
    if status:
        raise SystemExit(f"evproc ingest failed with exit {status}")
    written = _store_events(store)  # the row's rate divides what the process wrote, not what was asked
    shutil.rmtree(store, ignore_errors=True)
    return {"events": written, "seconds": wall, "cpu_s": cpu_s, "t_last_us": -1, "peak_rss_mib": rss_kib / 1024}


def _store_events(store: Path) -> int:
    """The event count a finished store records (its n_events attribute)."""
    import zarr

    return int(zarr.open_group(str(store), mode="r").attrs["n_events"])


def _ingest_start_up(_: str) -> dict:
    """`evproc ingest` of a 2-event file: the whole process's fixed cost (imports, numba cache)."""
    from evproc.events import Events
    from evproc.io.evt3_writer import Evt3Writer

    tiny = Path(tempfile.mkdtemp()) / "tiny.raw"
    with Evt3Writer(tiny, width=64, height=64) as w:
        w.write(Events.from_arrays([1, 2], [1, 2], [1, 2], [0, 1]))
    result = _ingest(str(tiny))
    shutil.rmtree(tiny.parent)
    return result


def _ingest_in_process(path: str, chunk_writes: str) -> dict:
    """`evproc.ingest.ingest` timed inside the process: decode + compression + zarr write, no start-up."""
    from evproc.ingest import ingest
    from evproc.store import StoreSettings

    store = DATA_DIR / f"bench_ingest_{chunk_writes}.zarr"
    start, cpu = time.perf_counter(), time.process_time()
    result = ingest([Path(path)], store, overwrite=True, progress=False,
                    store_settings=StoreSettings(chunk_writes=chunk_writes))
    seconds, cpu_s = time.perf_counter() - start, time.process_time() - cpu
    shutil.rmtree(store, ignore_errors=True)
    return {"events": result.events, "seconds": seconds, "cpu_s": cpu_s, "t_last_us": -1}


def bag_of(path: Path, packet_bytes: int) -> Path:
    """An mcap bag (cached beside ``path``) of ``path``'s EVT 3.0 payload in packets of ``packet_bytes``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from evproc.io.bag import MSG_DIR
    from evproc.io.raw_header import read_header

    bag = DATA_DIR / f"{path.stem}_bag{packet_bytes}"
    if bag.exists():
        return bag
    header = read_header(path)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgtype = "event_camera_msgs/msg/EventPacket"
    ts.register(get_types_from_msg((MSG_DIR / "event_camera_msgs" / "EventPacket.msg").read_text(), msgtype))
    T = ts.types
    tmp = bag.with_name(bag.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    with path.open("rb") as fh, Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/event_camera/events", msgtype, typestore=ts)
        fh.seek(header.data_offset)
        k = 0
        while chunk := fh.read(packet_bytes):
            stamp_ns = 1_700_000_000_000_000_000 + k * 1_000_000
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=0),
                                           frame_id="cam")
            msg = T[msgtype](header=hdr, height=header.height or 0, width=header.width or 0, seq=k, time_base=0,
                             encoding="evt3", is_bigendian=False, events=np.frombuffer(chunk, np.uint8))
            w.write(conn, stamp_ns, ts.serialize_cdr(msg, msgtype))
            k += 1
    os.replace(tmp, bag)
    return bag


def _decode_bag(path: str) -> dict:
    """Our bag reader: rosbags' mcap reading + deserialisation + the EVT 3.0 kernel, no store."""
    from evproc.io.rosbag_events import BagEventReader

    _warm_kernel()  # the same compiled word loop as the RAW reader's, loaded untimed as there
    n = 0
    t_last = -1
    start, cpu = time.perf_counter(), time.process_time()
    with BagEventReader(path) as reader:
        for events, _ in reader.chunks():
            n += len(events)
            if len(events):
                t_last = int(events.t[-1])
    return {"events": n, "seconds": time.perf_counter() - start, "cpu_s": time.process_time() - cpu,
            "t_last_us": t_last}


def _peak_rss_mib() -> float:
    """This process's peak resident memory (VmHWM), MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


WORKERS = {"ours": _decode_ours, "ours-2-threads": lambda path: _decode_ours(path, 2),
           "expelliarmus": _decode_expelliarmus, "evlib": _decode_evlib, "ingest": _ingest,
           "ingest-start-up": _ingest_start_up,
           "ingest-zarr": lambda path: _ingest_in_process(path, "zarr"),
           "ingest-direct": lambda path: _ingest_in_process(path, "direct"),
           "bag": _decode_bag, "ingest-bag": lambda path: _ingest_in_process(path, "direct")}


def drop_cache(path: Path) -> str:
    """Evict ``path`` from the page cache: drop_caches if permitted, else fadvise(DONTNEED)."""
    os.sync()
    try:
        Path("/proc/sys/vm/drop_caches").write_text("3\n")
        return "drop_caches"
    except OSError:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)
        return "fadvise"


def run_child(argv: list[str]) -> tuple[str, float, int, int, float]:
    """Run ``argv``; (stdout, wall s, peak RSS of it and its waited-for children in KiB, exit code, CPU s).

    The peak includes the high-water mark the child inherited from this process at fork."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=err, text=True)
        # os.wait4 (not Popen.wait) returns this child's own rusage: its peak RSS, not the session's.
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode:
            sys.stderr.write(err.read()[-2000:])
        return out.read(), wall, usage.ru_maxrss, proc.returncode, usage.ru_utime + usage.ru_stime


def measure(kind: str, path: Path, cold: bool) -> dict:
    how = drop_cache(path) if cold else "warm"
    out, _, _, status, _ = run_child([sys.executable, __file__, "--worker", kind, str(path)])
    name = {"ingest": "evproc ingest", "ingest-zarr": "ingest() zarr", "ingest-direct": "ingest() direct",
            "ingest-start-up": "start-up", "bag": "bag decode", "ingest-bag": "ingest() bag"}.get(kind, kind)
    if status:
        return {"name": name, "cache": how, "error": f"exit {status}"}
    result = json.loads(out.strip().splitlines()[-1])
    result.update(name=name, cache=how)
    return result


def _count_events(path: Path) -> int:
    """Events in an EVT 3.0 file (one untimed decode in a child process)."""
    out, _, _, status, _ = run_child([sys.executable, __file__, "--worker", "ours", str(path)])
    if status:
        raise SystemExit(f"{path}: cannot decode it as EVT 3.0 (exit {status})")
    return int(json.loads(out.strip().splitlines()[-1])["events"])


def ingest_available() -> bool:
    exe = shutil.which("evproc")
    return bool(exe) and subprocess.run([exe, "ingest", "--help"], capture_output=True).returncode == 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=100_000_000, help="events in the recording (default 100 M)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=2, help="warm runs per decoder (best is kept)")
    parser.add_argument("--no-evlib", action="store_true", help="skip evlib (about 2 M events/s: slow)")
    parser.add_argument("--no-cold", action="store_true", help="skip the cold-cache runs")
    parser.add_argument("--file", type=Path, help="measure this EVT 3.0 file instead of the generated LED one "
                        "(e.g. `evproc simulate uvdar --raw`'s recording.raw: a thesis-like word mix)")
    parser.add_argument("--bag", action="store_true", help="add the ROS bag rows (same events as EventPackets)")
    parser.add_argument("--packet-bytes", type=int, default=64 * 1024,
                        help="bytes of EVT 3.0 per EventPacket for --bag (default 64 KiB)")
    parser.add_argument("--worker", nargs=2, metavar=("KIND", "PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        result = WORKERS[args.worker[0]](args.worker[1])
        result.setdefault("peak_rss_mib", _peak_rss_mib())
        print(json.dumps(result))
        return 0
    DATA_DIR.mkdir(exist_ok=True)
    if args.file is not None:
        path = args.file.resolve()
        args.events = _count_events(path)  # for the file line; each row reports its own count
    else:
        path = DATA_DIR / f"led_evt3_{args.events}_s{args.seed}.raw"
        if not path.exists():
            start = time.perf_counter()
            generate(path, args.events, args.seed, SceneSettings())
            print(f"generated {path.name} in {time.perf_counter() - start:.1f} s")
    size_mib = path.stat().st_size / 2**20
    print(f"file: {path} ({size_mib:.0f} MiB, {args.events / 1e6:.0f} M events, "
          f"{path.stat().st_size / args.events:.2f} B/event), CPUs: {os.cpu_count()}")
    rows = []
    kinds = ["ours", "ours-2-threads", "expelliarmus"] + ([] if args.no_evlib else ["evlib"])
    for kind in kinds:
        repeats = 1 if kind == "evlib" else args.repeats
        warm = [measure(kind, path, False) for _ in range(repeats)]
        rows.append(min(warm, key=lambda r: r.get("seconds", np.inf)))
        if not args.no_cold and kind not in ("evlib", "ours-2-threads"):
            rows.append(measure(kind, path, True))
    for kind in ("ingest-zarr", "ingest-direct"):
        rows.append(min((measure(kind, path, False) for _ in range(args.repeats)),
                        key=lambda r: r.get("seconds", np.inf)))
    if args.bag:
        bag = bag_of(path, args.packet_bytes)
        for kind in ("bag", "ingest-bag"):
            rows.append(min((measure(kind, bag, False) for _ in range(args.repeats)),
                            key=lambda r: r.get("seconds", np.inf)))
    start_up = None
    if ingest_available():
        start_up = measure("ingest-start-up", path, False)
        rows.append(measure("ingest", path, False))
        if not args.no_cold:
            rows.append(measure("ingest", path, True))
    else:
        rows.append({"name": "evproc ingest", "cache": "-", "error": "`evproc ingest` is not available yet"})
    ours_warm = rows[0]["events"] / rows[0]["seconds"]
    n_file = rows[0]["events"]  # our decoder's count: the reference every other row must match
    ex_warm = next((r for r in rows if r["name"] == "expelliarmus" and r["cache"] == "warm" and "error" not in r
                    and r["events"] == n_file), None)
    ex_cpu = ex_warm["events"] / ex_warm["cpu_s"] if ex_warm else float("nan")
    print(f"\n{'decoder':<15} {'cache':<12} {'M events':>9} {'wall s':>8} {'M ev/s':>8} {'CPU s':>7} "
          f"{'CPU s/100M':>10} {'M ev/CPU-s':>10} {'peak MiB':>9} {'ours/this':>9} {'CPU-rate/expelliarmus':>21}"
          "  t_last_us")
    for r in rows:
        if "error" in r:
            print(f"{r['name']:<15} {r['cache']:<12} {r['error']}")
            continue
        rate = r["events"] / r["seconds"]
        if rate == 0:
            print(f"{r['name']:<15} {r['cache']:<12} decoded no events")
            continue
        # Ratios only between rows that handled the same events (a decoder that stops early has none).
        same = r["events"] == n_file
        ratios = (f"{ours_warm / rate:9.2f} {r['events'] / r['cpu_s'] / ex_cpu:21.2f}" if same
                  else f"{'-':>9} {'-':>21}")
        print(f"{r['name']:<15} {r['cache']:<12} {r['events'] / 1e6:9.1f} {r['seconds']:8.2f} {rate / 1e6:8.1f} "
              f"{r['cpu_s']:7.2f} {r['cpu_s'] / r['events'] * 1e8:10.2f} {r['events'] / r['cpu_s'] / 1e6:10.1f} "
              f"{r['peak_rss_mib']:9.0f} {ratios}  {r['t_last_us']}")
    if start_up is not None and "error" not in start_up:
        print(f"\n`evproc ingest` start-up (a 2-event file): {start_up['seconds']:.2f} s wall, "
              f"{start_up['cpu_s']:.2f} CPU-s, {start_up['peak_rss_mib']:.0f} MiB peak")
        for r in rows:
            if r["name"] == "evproc ingest" and "error" not in r and r["seconds"] > start_up["seconds"]:
                print(f"`evproc ingest` ({r['cache']}) past start-up: "
                      f"{r['events'] / (r['seconds'] - start_up['seconds']) / 1e6:.1f} M events/s, "
                      f"{(r['cpu_s'] - start_up['cpu_s']) / r['events'] * 1e8:.2f} CPU-s per 100 M events")
    if args.bag:
        by_name = {r["name"]: r for r in rows if r["cache"] == "warm" and "error" not in r}
        for bag_row, raw_row in (("bag decode", "ours"), ("ingest() bag", "ingest() direct")):
            if bag_row in by_name and raw_row in by_name:
                b, r = by_name[bag_row], by_name[raw_row]
                print(f"{bag_row} / {raw_row} (same events, {args.packet_bytes} B packets): "
                      f"{b['events'] / b['seconds'] / (r['events'] / r['seconds']):.2f} of the RAW file's "
                      f"events/s ({b['events'] / b['cpu_s'] / (r['events'] / r['cpu_s']):.2f} per CPU-s)")
    ours_rows = ("ours-2-threads", "ingest() zarr", "ingest() direct", "evproc ingest", "bag decode", "ingest() bag")
    for r in rows:
        if "error" not in r and r["events"] != n_file:
            if r["name"] in ours_rows:
                print(f"bench/ingest.py: FAIL: {r['name']} ({r['cache']}) handled {r['events']:,} events, our decoder "
                      f"{n_file:,}; no ratio is meaningful", file=sys.stderr)
                return 1
            print(f"{r['name']} ({r['cache']}) decoded {r['events']:,} of the file's {n_file:,} events "
                  "(it stops early, e.g. at an EXT_TRIGGER word, which expelliarmus rejects): no ratio for it")
    print(f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: wall-clock rates are shared-machine "
          "rates; 'M ev/CPU-s' divides by the process's own CPU time (ingest: all its threads).")
    print("t_last_us differs where a decoder mis-times EVT 3.0: expelliarmus adds 4096 us per TIME_LOW "
          "decrease, evlib does not count 24-bit wraps (see tests/io/test_evt3.py).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
