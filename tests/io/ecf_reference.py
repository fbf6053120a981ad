"""A literal, slow ECF encoder and decoder written from prophesee-ai/hdf5_ecf's ``ecf_codec.cpp``.

They share no code with ``evproc.io.ecf``; they exist only to check it (and to make ECF chunks,
as no HDF5 ECF plugin is installed here). One buffer holds up to 65 535 events with
non-decreasing t. ``mode`` picks the coordinate layout: 'ys_xs_ps' (three uint32 per four events),
'xs_ps' (y runs, then three uint16 per four events), 'masked' (y runs, x with a 5-column mask, p
runs) or 'auto' (the codec's choice: its should_pack_* heuristics on the first quarter).
"""

from __future__ import annotations

import struct


def _choose(xs, ys):
    n = len(xs)
    head = n if n < 16 else int(0.25 * n + 0.5)
    threshold = int(head * 20.0 / 100 + 0.5)
    count, prev = 0, ys[0]
    for i in range(1, head):
        if ys[i] == prev:
            count += 1
            if count > threshold:
                break
        else:
            prev = ys[i]
    else:
        return "ys_xs_ps"
    threshold = int(head * 8.0 / 100 + 0.5)
    count, cur, prev = 0, xs[0], xs[0]
    for i in range(1, head):
        if prev < xs[i] <= cur + 5:
            count += 1
            if count > threshold:
                return "masked"
        else:
            cur = xs[i]
        prev = xs[i]
    return "xs_ps"


def encode(ts, xs, ys, ps, mode: str = "auto") -> bytes:
    n = len(ts)
    ts, xs, ys, ps = list(map(int, ts)), list(map(int, xs)), list(map(int, ys)), list(map(int, ps))
    if mode == "auto":
        mode = _choose(xs, ys)
    pad = 4 - n % 4 if n % 4 else 0  # the packed layouts read whole groups of four
    xs_pad, ys_pad, ps_pad = xs + [0] * 5, ys + [0] * pad, ps + [0] * pad
    out = bytearray(struct.pack("<I", n << 2 | (mode == "ys_xs_ps") << 1 | (mode == "xs_ps")))
    out += struct.pack("<Q", ts[0])
    cur, i = ts[0], 0
    while i < n:
        if ts[i] >= cur + 15:
            dt = ts[i] - cur
            while dt > 0:
                out.append(0xF0 | (dt & 0xF))
                dt >>= 4
            cur = ts[i]
        step = ts[i] - cur
        cur = ts[i]
        c = 1
        while i + c < n and ts[i + c] == cur:
            c += 1
        if c >= 15:
            out += bytes([step << 4 | 0xF, c & 0xFF, c >> 8])
        else:
            out.append(step << 4 | c)
        i += c
    if mode == "ys_xs_ps":
        xs_pad = xs + [0] * pad
        for i in range(0, n, 4):
            v = [(ys_pad[i + j] << 12) | (xs_pad[i + j] << 1) | ps_pad[i + j] for j in range(4)]
            out += struct.pack("<III", (v[0] << 8 | (v[1] & 0xFF)) & 0xFFFFFFFF,
                               ((v[1] >> 8) << 16 | (v[2] & 0xFFFF)) & 0xFFFFFFFF,
                               ((v[2] >> 16) << 24 | (v[3] & 0xFFFFFF)) & 0xFFFFFFFF)
        return bytes(out)
    i = 0
    while i < n:
        c = 1
        while i + c < n and ys[i + c] == ys[i]:
            c += 1
        out += struct.pack("<HH", ys[i] << 5 | 0x1F, c) if c >= 31 else struct.pack("<H", ys[i] << 5 | c)
        i += c
    if mode == "xs_ps":
        xs_pad = xs + [0] * pad
        for i in range(0, n, 4):
            v = [(xs_pad[i + j] << 1) | ps_pad[i + j] for j in range(4)]
            out += struct.pack("<HHH", (v[0] << 4 | (v[1] & 0xF)) & 0xFFFF, ((v[1] >> 4) << 8 | (v[2] & 0xFF)) & 0xFFFF,
                               ((v[2] >> 8) << 12 | (v[3] & 0xFFF)) & 0xFFFF)
        return bytes(out)
    i = 0
    while i < n:
        x, word = xs[i], xs[i] << 5
        i += 1
        for j in range(5):
            if i < n and xs_pad[i] == x + j + 1:
                word |= 1 << (4 - j)
                i += 1
        out += struct.pack("<H", word)
    i = 0
    while i < n:
        c = 1
        while i + c < n and ps[i + c] == ps[i]:
            c += 1
        out += bytes([ps[i] << 7 | 0x7F, c & 0xFF, c >> 8]) if c >= 127 else bytes([ps[i] << 7 | c])
        i += c
    return bytes(out)


def decode(buf: bytes):
    """(t, x, y, p) lists of one ECF buffer, as ecf_codec.cpp's Decoder reads it."""
    (header,) = struct.unpack_from("<I", buf, 0)
    n, all_packed, xp_packed = header >> 2, header >> 1 & 1, header & 1
    (cur,) = struct.unpack_from("<Q", buf, 4)
    pos, ts = 12, []
    while len(ts) < n:
        v = buf[pos]
        dt, c = v >> 4, v & 0xF
        if dt != 0xF:
            cur += dt
            if c == 0xF:
                c = buf[pos + 1] | buf[pos + 2] << 8
                pos += 2
            ts += [cur] * c
            pos += 1
        else:
            jump, k = 0, 0
            while dt == 0xF:
                jump |= c << (4 * k)
                k += 1
                pos += 1
                dt, c = buf[pos] >> 4, buf[pos] & 0xF
            cur += jump
    xs, ys, ps = [], [], []
    if all_packed:
        while len(xs) < n:
            w0, w1, w2 = struct.unpack_from("<III", buf, pos)
            pos += 12
            for v in (w0 >> 8, (w0 & 0xFF) | (w1 >> 16) << 8, (w1 & 0xFFFF) | (w2 >> 24) << 16, w2 & 0xFFFFFF):
                ys.append(v >> 12 & 0x7FF)
                xs.append(v >> 1 & 0x7FF)
                ps.append(v & 1)
        return ts[:n], xs[:n], ys[:n], ps[:n]
    while len(ys) < n:
        (v,) = struct.unpack_from("<H", buf, pos)
        c = v & 0x1F
        if c == 0x1F:
            (c,) = struct.unpack_from("<H", buf, pos + 2)
            pos += 2
        ys += [v >> 5] * c
        pos += 2
    if xp_packed:
        while len(xs) < n:
            w0, w1, w2 = struct.unpack_from("<HHH", buf, pos)
            pos += 6
            for v in (w0 >> 4, (w0 & 0xF) | (w1 >> 8) << 4, (w1 & 0xFF) | (w2 >> 12) << 8, w2 & 0xFFF):
                xs.append(v >> 1)
                ps.append(v & 1)
        return ts[:n], xs[:n], ys[:n], ps[:n]
    while len(xs) < n:
        (v,) = struct.unpack_from("<H", buf, pos)
        pos += 2
        xs.append(v >> 5)
        xs += [(v >> 5) + j + 1 for j in range(5) if v >> (4 - j) & 1]
    while len(ps) < n:
        v = buf[pos]
        c = v & 0x7F
        if c == 0x7F:
            c = buf[pos + 1] | buf[pos + 2] << 8
            pos += 2
        ps += [v >> 7] * c
        pos += 1
    return ts[:n], xs[:n], ys[:n], ps[:n]
