#!/usr/bin/env python3
"""Write tests/corpus/wire: byte streams of radbake frames (4-byte big-endian
length + Envelope), encoded here by hand from the protobuf rules and
proto/radbake.proto, independently of proto/wire.c. Files named ok-* must be
accepted whole (every frame decodes, the stream ends on a frame boundary);
files named bad-* must be refused somewhere (reader, decoder or at EOF).
The replay test (tests/fuzz-wire.c) checks both; libFuzzer starts from them.
Run from the project root: python3 tests/corpus/gen-wire-corpus.py"""
import os
import struct

d = os.path.join("tests", "corpus", "wire")
os.makedirs(d, exist_ok=True)
for f in os.listdir(d):
    os.remove(os.path.join(d, f))


def varint(v):
    out = b""
    while True:
        c = v & 0x7F
        v >>= 7
        if v:
            out += bytes([c | 0x80])
        else:
            return out + bytes([c])


def zz(v):
    return (v << 1) ^ (v >> 63) if v >= 0 else ((-v) << 1) - 1


def u(field, v):
    return varint(field << 3) + varint(v)


def s(field, data):
    if isinstance(data, str):
        data = data.encode()
    return varint(field << 3 | 2) + varint(len(data)) + data


def dbl(field, v):
    return varint(field << 3 | 1) + struct.pack("<d", v)


def packed(field, values, sint=False):
    return s(field, b"".join(varint(zz(v) if sint else v) for v in values))


def packed_double(field, values):
    return s(field, b"".join(struct.pack("<d", v) for v in values))


VERSION = 2  # proto/wire.h WIRE_VERSION


def env(body_field, body, version=VERSION):
    return u(1, version) + s(body_field, body)


def frame(payload):
    return struct.pack(">I", len(payload)) + payload


def write(name, data):
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


params = u(2, 4) + u(3, 1) + dbl(5, 1e-3) + u(8, 1)
nonce = bytes(range(32))
kx = bytes(range(100, 132))  # any 32 bytes decode; only the handshake checks the key
tree_key = bytes(range(1, 33))  # Iterate.tree_key: 32 bytes, not all zero
iterate_head = (u(1, 5) + u(2, 3) + u(3, zz(-7)) + packed(4, [10, 1, 1]) + packed(5, [0]) +
                packed(6, [10, 2]) + packed_double(7, [0.5, 0.25, 0, 0, 0, 1e-3]))
result_head = (u(1, 5) + u(2, 3) + u(3, zz(-7)) + packed(4, [10, 1, 1]) + u(6, 4000) +
               packed(7, [3, 2, 5]) + packed(8, [7, -3, 0], True) + packed(9, [0, 9, 1], True) +
               packed(10, [1, 0, -1], True))

ok = {
    "hello-client": env(10, u(1, 1) + s(2, "cli host") + s(3, "radbake 0.1.0") + s(5, kx)),
    "hello-worker": env(10, u(1, 2) + s(2, "w1") + u(4, 8) + s(5, kx)),
    "challenge": env(11, s(1, nonce) + u(2, 1) + s(3, kx)),
    "challenge-no-token": env(11, s(1, nonce)),
    "auth-mac": env(12, s(1, bytes(32))),
    "auth-none": env(12, b""),
    "welcome": env(13, u(1, 7) + s(2, "radbaked") + u(3, 5000) + u(4, 64 << 20)),
    "error": env(14, u(1, 4) + s(2, "no job 9\n\tsee the log \u00e9") + u(3, 9)),
    "heartbeat": env(15, u(1, 123456789)),
    "submit": env(20, s(1, "box.obj") + u(2, 1) + s(3, "v 0 0 0\n") +
                  s(4, s(1, "box.mtl") + s(2, "newmtl a\n")) + s(5, params) +
                  s(6, dbl(1, 1) + dbl(2, 2) + dbl(3, 3) + dbl(4, 0.5) + dbl(5, 0.5) + dbl(6, 0.5))),
    "status": env(21, u(1, 5)),
    "list": env(22, b""),
    "workers": env(23, b""),
    "stop": env(24, u(1, 5)),
    "cancel": env(25, u(1, 5)),
    "resume": env(26, u(1, 5)),
    "fetch": env(27, u(1, 5) + s(2, "lightmap.hdr")),
    "job-info": env(30, u(1, 5) + u(2, 3) + s(3, "box.obj") + u(4, 12) + dbl(5, 0.02)),
    "job-list": env(31, s(1, u(1, 5) + u(2, 5) + s(3, "a.obj")) + s(1, u(1, 6) + u(2, 1) + s(3, "b.obj"))),
    "worker-list": env(32, s(1, s(1, "w1") + u(2, 1) + u(4, 8) + u(5, 3)) +
                       s(1, s(1, "w2") + u(2, 3) + u(3, 5) + u(4, 2) + u(5, 4))),
    "fetch-chunk": env(33, u(1, 5) + s(2, "report.json") + u(4, 4) + s(5, "{}\n\n") + u(6, 1) + u(7, 1)),
    "assign": env(40, u(1, 5) + u(2, 1200) + u(3, 40) + u(4, 2) + packed(5, [0, 1, 1, 7]) +
                  packed(6, [1]) + s(7, params) + s(8, b"\x00geometry") + s(9, b"pvs")),
    "ready": env(41, u(1, 5)),
    "iterate": env(42, iterate_head),
    "result": env(43, result_head),
    "release": env(44, u(1, 5)),
    # the reduction tree: a worker's listener, a node below a parent, a
    # root, a sum of several shares, and a peer link's two frames
    "hello-worker-peer-port": env(10, u(1, 2) + s(2, "w2") + u(4, 4) + s(5, kx) + u(6, 7744)),
    "iterate-tree-node": env(42, iterate_head + u(8, 4) + u(9, 1) + s(10, "10.0.0.2:7744") + u(11, 1) +
                             packed(12, [6, 3, 191]) + s(13, tree_key) + u(14, 250) + u(15, 900)),
    "iterate-tree-root": env(42, u(1, 5) + u(2, 3) + u(8, 2) + u(9, 1) + packed(12, [0, 1, 3]) +
                             s(13, tree_key) + u(14, 1000)),
    "result-tree-sum": env(43, result_head + packed(11, [0, 1, 1, 5]) + u(12, 48213)),
    "partial": env(45, u(1, 5) + u(2, 3) + u(3, 2) + u(4, 1) + s(5, bytes(range(40)))),
    "partial-taken": env(46, u(1, 5) + u(2, 3) + u(3, 2)),
    # the luxel phase: parts 0, 2, 3 of 9, with the solution (1200 patches,
    # as the replay's dims) and without; one part's charts back
    "light-work": env(47, u(1, 5) + u(2, 9) + packed(3, [0, 2, 1]) +
                      s(4, b"".join(struct.pack("<ddd", 0.5 * i, 1e-3, i % 7) for i in range(1200)))),
    "light-work-no-radiance": env(47, u(1, 5) + u(2, 9) + packed(3, [4, 4])),
    "light-result": env(48, u(1, 5) + u(2, 3) + s(3, bytes(range(64))) + dbl(4, 1.25)),
    # an overshooting job: an Iterate with its ambient and a negative
    # unshot, a result with negative light
    "iterate-overshoot": env(42, u(1, 5) + packed(6, [1]) + packed_double(7, [1, -2, 3]) +
                             packed_double(16, [0.25, 0, 1e-3])),
    "result-negative-value": env(43, u(1, 5) + packed(7, [4]) + packed(8, [-1], True) +
                                 packed(9, [0], True) + packed(10, [0], True)),
}
for name, p in ok.items():
    write("ok-" + name, frame(p))
write("ok-stream", b"".join(frame(ok[k]) for k in ("hello-worker", "welcome", "assign", "iterate",
                                                     "result", "heartbeat", "release")))
write("ok-empty-stream", b"")
write("ok-peer-link-stream", frame(ok["partial"]) + frame(ok["partial-taken"]))

bad = {
    "version-1": frame(env(15, u(1, 1), version=1)),
    "version-3": frame(env(15, u(1, 1), version=3)),
    "hello-no-kx": frame(env(10, u(1, 2) + s(2, "w1") + u(4, 8))),
    "hello-short-kx": frame(env(10, u(1, 2) + s(2, "w1") + u(4, 8) + s(5, kx[:31]))),
    "challenge-token-no-kx": frame(env(11, s(1, nonce) + u(2, 1))),
    "challenge-kx-no-token": frame(env(11, s(1, nonce) + s(3, kx))),
    "version-0": frame(b""),
    "no-body": frame(u(1, VERSION)),
    "two-bodies": frame(env(15, u(1, 1)) + s(21, u(1, 2))),
    "body-twice": frame(env(15, u(1, 1)) + s(15, u(1, 2))),
    "unknown-body": frame(env(16, u(1, 1))),
    "unknown-field": frame(env(10, u(1, 1) + s(2, "a") + u(9, 5))),
    "hello-no-role": frame(env(10, s(2, "a") + s(5, kx))),
    "hello-bad-name": frame(env(10, u(1, 1) + s(2, "a\x01b") + s(5, kx))),
    "challenge-short-nonce": frame(env(11, s(1, nonce[:31]))),
    "auth-short-mac": frame(env(12, s(1, bytes(31)))),
    "error-bad-utf8": frame(env(14, u(1, 1) + s(2, b"\xc3\x28"))),
    "submit-no-params": frame(env(20, s(1, "box.obj") + u(2, 1) + s(3, "v"))),
    "submit-path-name": frame(env(20, s(1, "../box.obj") + u(2, 1) + s(3, "v") + s(5, params))),
    "submit-nan-light": frame(env(20, s(1, "box.obj") + u(2, 1) + s(3, "v") + s(5, params) +
                                  s(6, dbl(1, float("nan"))))),
    "status-zero-id": frame(env(21, b"")),
    "fetch-chunk-past-end": frame(env(33, u(1, 5) + s(2, "a.hdr") + u(3, 3) + u(4, 4) + s(5, "xy"))),
    "assign-leaf-out-of-range": frame(env(40, u(1, 5) + u(2, 10) + u(3, 4) + packed(5, [1, 3]) +
                                          s(7, params) + s(8, "g"))),
    "iterate-unshot-count": frame(env(42, u(1, 5) + packed(6, [1, 1]) + packed_double(7, [1, 2, 3, 4]))),
    "iterate-negative-unshot": frame(env(42, u(1, 5) + packed(6, [1]) + packed_double(7, [1, -2, 3]))),
    "result-receiver-out-of-range": frame(env(43, u(1, 5) + packed(7, [1199, 1]) + packed(8, [1, 0], True) +
                                              packed(9, [0, 0], True) + packed(10, [0, 0], True))),
    "result-receivers-repeat": frame(env(43, u(1, 5) + packed(7, [4, 0]) + packed(8, [1, 0], True) +
                                         packed(9, [0, 0], True) + packed(10, [0, 0], True))),
    "result-zero-receiver": frame(env(43, u(1, 5) + packed(7, [4]) + packed(8, [0], True) +
                                      packed(9, [0], True) + packed(10, [0], True))),
    "result-value-below-range": frame(env(43, u(1, 5) + packed(7, [4]) + packed(8, [-(1 << 62)], True) +
                                          packed(9, [0], True) + packed(10, [0], True))),
    "iterate-ambient-two-values": frame(env(42, u(1, 5) + packed_double(16, [0.25, 0]))),
    "iterate-negative-ambient": frame(env(42, u(1, 5) + packed_double(16, [0.25, -1, 0]))),
    "result-count-mismatch": frame(env(43, u(1, 5) + packed(7, [4, 1]) + packed(8, [1], True) +
                                       packed(9, [0, 0], True) + packed(10, [0, 0], True))),
    "truncated-header": frame(ok["heartbeat"])[:3],
    "truncated-payload": frame(ok["submit"])[:-5],
    "oversized-4gib": b"\xff\xff\xff\xff" + b"\x08\x02",
    "oversized-1gib-plus": struct.pack(">I", (1 << 30) + 1) + b"\x08",
    "malformed-varint": frame(b"\x08\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01"),
    "length-past-end": frame(b"\x08\x02\x7a\x05\x08"),
    "group-wire-type": frame(b"\x08\x02\x7b\x7c"),
    "garbage": bytes((i * 37 + 11) & 0xFF for i in range(300)),
    "good-then-bad": frame(ok["hello-client"]) + frame(env(15, u(1, 1), version=1)),
    "hello-client-peer-port": frame(env(10, u(1, 1) + s(2, "cli") + s(5, kx) + u(6, 7744))),
    "iterate-tree-short-key": frame(env(42, u(1, 5) + u(9, 1) + s(13, tree_key[:31]))),
    "iterate-tree-zero-key": frame(env(42, u(1, 5) + u(9, 1) + s(13, bytes(32)))),
    "iterate-key-without-tree": frame(env(42, u(1, 5) + s(13, tree_key))),
    "iterate-parent-without-tree": frame(env(42, u(1, 5) + s(10, "10.0.0.2:7744"))),
    "iterate-parent-not-an-address": frame(env(42, u(1, 5) + u(9, 1) + s(10, "not an address") + u(11, 1) +
                                               s(13, tree_key))),
    "iterate-child-is-share": frame(env(42, u(1, 5) + u(8, 4) + u(9, 1) + packed(12, [2, 2]) + s(13, tree_key))),
    "iterate-children-repeat": frame(env(42, u(1, 5) + u(9, 1) + packed(12, [3, 0]) + s(13, tree_key))),
    "iterate-nine-children": frame(env(42, u(1, 5) + u(9, 1) + packed(12, [1] * 9) + s(13, tree_key))),
    "result-shares-repeat": frame(env(43, result_head + packed(11, [5, 0]))),
    "partial-short-sealed": frame(env(45, u(1, 5) + u(3, 2) + u(4, 1) + s(5, bytes(16)))),
    "partial-same-share": frame(env(45, u(1, 5) + u(3, 2) + u(4, 2) + s(5, bytes(40)))),
    "partial-taken-zero-id": frame(env(46, u(3, 2))),
    "light-work-parts-repeat": frame(env(47, u(1, 5) + u(2, 9) + packed(3, [1, 0]))),
    "light-work-part-past-nparts": frame(env(47, u(1, 5) + u(2, 9) + packed(3, [2, 7]))),
    "light-work-nparts-0": frame(env(47, u(1, 5) + packed(3, [0]))),
    "light-work-nparts-1025": frame(env(47, u(1, 5) + u(2, 1025) + packed(3, [0]))),
    "light-work-no-parts": frame(env(47, u(1, 5) + u(2, 9))),
    "light-work-radiance-short": frame(env(47, u(1, 5) + u(2, 9) + packed(3, [0]) + s(4, bytes(24 * 1199)))),
    "light-work-radiance-nan": frame(env(47, u(1, 5) + u(2, 9) + packed(3, [0]) +
                                         s(4, bytes(24 * 17) + struct.pack("<d", float("nan")) +
                                           bytes(24 * 1200 - 24 * 17 - 8)))),
    "light-result-no-charts": frame(env(48, u(1, 5) + u(2, 3) + dbl(4, 1))),
    "light-result-negative-seconds": frame(env(48, u(1, 5) + u(2, 3) + s(3, "c") + dbl(4, -1))),
    "light-result-part-1024": frame(env(48, u(1, 5) + u(2, 1024) + s(3, "c"))),
}
for name, data in bad.items():
    write("bad-" + name, data)
print("wrote %d files to %s" % (len(ok) + 2 + len(bad), d))
