#!/usr/bin/env python3
"""Write tests/corpus/bsp: seeds for the .bsp reader's fuzzer and for
TEST(bspfile_corpus) -- small valid levels (the bundled BSP29 files of
tests/data/bsp, their BSP2 and 2PSB conversions, one with a BSPX
directory, a tiny Quake 2 level built here) and one file per kind of
malformed input: truncations, flipped counts and lengths, out-of-range
indices, huge and negative offsets, overlapping lumps, bad BSPX
directories. ok-* must parse, bad-* must fail. Run from the project root:
python3 tests/corpus/gen-bsp-corpus.py"""
import os
import struct

src = os.path.join("tests", "data", "bsp")
d = os.path.join("tests", "corpus", "bsp")
os.makedirs(d, exist_ok=True)
for old in os.listdir(d):
    if old.startswith("ok-") or old.startswith("bad-"):
        os.remove(os.path.join(d, old))


def write(name, data):
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def read(name):
    with open(os.path.join(src, name), "rb") as f:
        return f.read()


def lumps(data, n=15, base=4):
    return [struct.unpack_from("<ii", data, base + 8 * i) for i in range(n)]


def assemble(head, parts):
    """head bytes, then the directory, then the lumps in index order, 4-aligned."""
    pos = len(head) + 8 * len(parts)
    dirb = b""
    body = b""
    for p in parts:
        dirb += struct.pack("<ii", pos, len(p))
        pad = (-len(p)) % 4
        body += p + b"\0" * pad
        pos += len(p) + pad
    return head + dirb + body


def split(data, n=15, base=4):
    return [data[o:o + l] for o, l in lumps(data, n, base)]


def poke(data, at, fmt, value):
    b = bytearray(data)
    struct.pack_into(fmt, b, at, value)
    return bytes(b)


def lump_at(data, i, base=4):
    return struct.unpack_from("<i", data, base + 8 * i)[0]


# ---- valid levels --------------------------------------------------------------
sun = read("q1_sunlight.unlit.bsp")
sunlit = read("q1_sunlight.ericw-direct.bsp")
wall = read("deprecated_light_near_wall.ericw-direct.bsp")
write("ok-q1-sunlight-unlit.bsp", sun)
write("ok-q1-sunlight-lit.bsp", sunlit)
write("ok-q1-light-near-wall.bsp", wall)


def to_bsp2(data, floats):
    """BSP29 -> BSP2 (floats) or 2PSB: 32-bit faces, nodes, leafs,
    marksurfaces, edges, clipnodes."""
    L = split(data)
    nnodes = len(L[5]) // 24
    faces = b""
    for k in range(len(L[7]) // 20):
        pl, side, fe, ne, ti = struct.unpack_from("<HHiHH", L[7], 20 * k)
        faces += struct.pack("<iiiii", pl, side, fe, ne, ti) + L[7][20 * k + 12:20 * k + 20]
    nodes = b""
    for k in range(len(L[5]) // 24):
        pl, c0, c1 = struct.unpack_from("<iHH", L[5], 24 * k)
        b = struct.unpack_from("<6h", L[5], 24 * k + 8)
        ff, nf = struct.unpack_from("<HH", L[5], 24 * k + 20)
        ch = [c if c < nnodes else -1 - (0xffff - c) for c in (c0, c1)]
        nodes += struct.pack("<iii", pl, *ch)
        nodes += struct.pack("<6f", *b) if floats else struct.pack("<6h", *b)
        nodes += struct.pack("<II", ff, nf)
    leafs = b""
    for k in range(len(L[10]) // 28):
        c, vo = struct.unpack_from("<ii", L[10], 28 * k)
        b = struct.unpack_from("<6h", L[10], 28 * k + 8)
        fm, nm = struct.unpack_from("<HH", L[10], 28 * k + 20)
        leafs += struct.pack("<ii", c, vo)
        leafs += struct.pack("<6f", *b) if floats else struct.pack("<6h", *b)
        leafs += struct.pack("<II", fm, nm) + L[10][28 * k + 24:28 * k + 28]
    marks = b"".join(struct.pack("<I", v) for v in struct.unpack("<%dH" % (len(L[11]) // 2), L[11]))
    edges = b"".join(struct.pack("<I", v) for v in struct.unpack("<%dH" % (len(L[12]) // 2), L[12]))
    clip = b""
    for k in range(len(L[9]) // 8):
        pl, c0, c1 = struct.unpack_from("<ihh", L[9], 8 * k)
        clip += struct.pack("<iii", pl, c0, c1)
    L[5], L[7], L[9], L[10], L[11], L[12] = nodes, faces, clip, leafs, marks, edges
    return assemble(b"BSP2" if floats else b"2PSB", L)


bsp2 = to_bsp2(sunlit, True)
psb = to_bsp2(sunlit, False)
write("ok-q1-bsp2.bsp", bsp2)
write("ok-q1-2psb.bsp", psb)


def with_bspx(data, entries):
    end = max(o + l for o, l in lumps(data))
    out = data[:end] + b"\0" * ((-end) % 4)
    head = len(out)
    pos = head + 8 + 32 * len(entries)
    dirb = b"BSPX" + struct.pack("<I", len(entries))
    body = b""
    for name, blob in entries:
        dirb += name.ljust(24, b"\0") + struct.pack("<II", pos, len(blob))
        pad = (-len(blob)) % 4
        body += blob + b"\0" * pad
        pos += len(blob) + pad
    return out + dirb + body


write("ok-q1-bspx.bsp", with_bspx(sunlit, [(b"RGBLIGHTING", b"\x10\x20\x30" * 8), (b"LMSHIFT", b"\x04" * 6)]))


def tiny_q2():
    """A Quake 2 level of one 64x64 floor: one node splitting two leafs,
    one cluster, 2x2 luxels of RGB light."""
    planes = struct.pack("<4fi", 0, 0, 1, 0, 2)
    verts = b"".join(struct.pack("<3f", x, y, 0) for x, y in ((0, 0), (0, 64), (64, 64), (64, 0)))
    edges = struct.pack("<10H", 0, 0, 0, 1, 1, 2, 2, 3, 3, 0)
    surfedges = struct.pack("<4i", 1, 2, 3, 4)
    texinfo = struct.pack("<8f", 1, 0, 0, 0, 0, 1, 0, 0) + struct.pack("<ii", 0, 0) + b"e1u1/floor".ljust(32, b"\0") + struct.pack("<i", -1)
    faces = struct.pack("<HhiHh4Bi", 0, 0, 0, 4, 0, 0, 255, 255, 255, 0)
    lighting = bytes(range(5 * 5 * 3))
    node = struct.pack("<iii6hHH", 0, -1, -2, 0, 0, -16, 64, 64, 16, 0, 1)
    leafs = struct.pack("<ihh6hHHHH", 0, 0, 0, 0, 0, 0, 64, 64, 16, 0, 1, 0, 0)
    leafs += struct.pack("<ihh6hHHHH", 1, -1, 0, 0, 0, -16, 64, 64, 0, 0, 0, 0, 0)
    leaffaces = struct.pack("<H", 0)
    vis = struct.pack("<iii", 1, 12, 13) + b"\x01\x01"
    models = struct.pack("<9f3i", 0, 0, -16, 64, 64, 16, 0, 0, 0, 0, 0, 1)
    ents = b'{\n"classname" "worldspawn"\n}\n{\n"classname" "info_player_start"\n"origin" "32 32 8"\n}\n\0'
    parts = [ents, planes, verts, vis, node, texinfo, faces, lighting, leafs, leaffaces, b"", edges, surfedges,
             models, b"", b"", b"", b"", b""]
    return assemble(b"IBSP" + struct.pack("<i", 38), parts)


q2 = tiny_q2()
write("ok-q2-tiny.bsp", q2)

# ---- truncations ------------------------------------------------------------------
write("bad-empty.bsp", b"")
write("bad-trunc-3.bsp", sunlit[:3])
write("bad-trunc-header.bsp", sunlit[:60])
write("bad-trunc-half.bsp", sunlit[:len(sunlit) // 2])
write("bad-trunc-last-byte.bsp", sunlit[:max(o + l for o, l in lumps(sunlit)) - 1])
write("bad-trunc-q2-header.bsp", q2[:100])
write("bad-trunc-q2-lump.bsp", q2[:len(q2) - 40])
write("bad-trunc-bsp2.bsp", bsp2[:len(bsp2) - 9])

# ---- headers -----------------------------------------------------------------------
write("bad-version-30.bsp", poke(sunlit, 0, "<i", 30))
write("bad-version-28.bsp", poke(sunlit, 0, "<i", 28))
write("bad-q2-version-46.bsp", poke(q2, 4, "<i", 46))

# ---- the directory: flipped lengths, huge and negative offsets, overlap -----------
write("bad-faces-len-not-multiple.bsp", poke(sunlit, 4 + 8 * 7 + 4, "<i", lumps(sunlit)[7][1] + 1))
write("bad-faces-len-huge.bsp", poke(sunlit, 4 + 8 * 7 + 4, "<i", 0x7ffffff0))
write("bad-edges-ofs-huge.bsp", poke(sunlit, 4 + 8 * 12, "<i", 0x7fffffff))
write("bad-verts-ofs-negative.bsp", poke(sunlit, 4 + 8 * 3, "<i", -8))
write("bad-lump-in-header.bsp", poke(sunlit, 4 + 8 * 13, "<i", 16))
write("bad-lumps-overlap.bsp", poke(sunlit, 4 + 8 * 12, "<i", lumps(sunlit)[13][0]))
write("bad-q2-vis-len-huge.bsp", poke(q2, 8 + 8 * 3 + 4, "<i", 0x40000000))

# ---- out-of-range indices ------------------------------------------------------------
F = lump_at(sunlit, 7)
write("bad-face-plane.bsp", poke(sunlit, F + 0, "<H", 0xffff))
write("bad-face-firstedge.bsp", poke(sunlit, F + 4, "<i", 0x7fffffff))
write("bad-face-numedges-0.bsp", poke(sunlit, F + 8, "<H", 0))
write("bad-face-texinfo.bsp", poke(sunlit, F + 10, "<H", 0x7fff))
write("bad-face-lightofs.bsp", poke(sunlit, F + 16, "<i", 0x7ffffff0))
write("bad-face-lightofs-negative.bsp", poke(sunlit, F + 16, "<i", -5))
write("bad-edge-vertex.bsp", poke(sunlit, lump_at(sunlit, 12) + 6, "<H", 0xfff0))
write("bad-surfedge-intmin.bsp", poke(sunlit, lump_at(sunlit, 13) + 4, "<i", -0x80000000))
write("bad-surfedge-range.bsp", poke(sunlit, lump_at(sunlit, 13) + 4, "<i", 99999))
write("bad-node-child.bsp", poke(sunlit, lump_at(sunlit, 5) + 4, "<H", 0x7000))
write("bad-node-plane.bsp", poke(sunlit, lump_at(sunlit, 5), "<i", -3))
write("bad-node-faces.bsp", poke(sunlit, lump_at(sunlit, 5) + 22, "<H", 0xffff))
write("bad-leaf-marks.bsp", poke(sunlit, lump_at(sunlit, 10) + 28 + 22, "<H", 0xffff))
write("bad-leaf-visofs.bsp", poke(sunlit, lump_at(sunlit, 10) + 28 + 4, "<i", 0x10000))
write("bad-marksurface.bsp", poke(sunlit, lump_at(sunlit, 11), "<H", 0xffff))
write("bad-model-faces.bsp", poke(sunlit, lump_at(sunlit, 14) + 60, "<i", 0x7fffffff))
write("bad-model-headnode.bsp", poke(sunlit, lump_at(sunlit, 14) + 36, "<i", 0x7fffffff))
write("bad-model-visleafs.bsp", poke(sunlit, lump_at(sunlit, 14) + 52, "<i", 100000))
write("bad-miptex-count.bsp", poke(sunlit, lump_at(sunlit, 2), "<i", 0x7fffffff))
write("bad-miptex-offset.bsp", poke(sunlit, lump_at(sunlit, 2) + 4, "<i", 0x7fffff00))
write("bad-plane-nan.bsp", poke(sunlit, lump_at(sunlit, 1), "<I", 0x7fc00000))
write("bad-vertex-inf.bsp", poke(sunlit, lump_at(sunlit, 3) + 8, "<I", 0x7f800000))
write("bad-texinfo-nan.bsp", poke(sunlit, lump_at(sunlit, 6) + 12, "<I", 0xffc00000))
write("bad-bsp2-face-plane.bsp", poke(bsp2, lump_at(bsp2, 7), "<i", 1 << 30))
write("bad-bsp2-node-child.bsp", poke(bsp2, lump_at(bsp2, 5) + 4, "<i", -(1 << 30)))
write("bad-bsp2-edge.bsp", poke(bsp2, lump_at(bsp2, 12) + 8, "<I", 0xffffffff))
write("bad-2psb-leaf-marks.bsp", poke(psb, lump_at(psb, 10) + 32 + 20, "<I", 0x7fffffff))
Q2 = lambda i: lump_at(q2, i, 8)
write("bad-q2-leaf-cluster.bsp", poke(q2, Q2(8) + 4, "<h", 7))
write("bad-q2-vis-offset.bsp", poke(q2, Q2(3) + 4, "<i", 999))
write("bad-q2-vis-count.bsp", poke(q2, Q2(3), "<i", 0x7fffffff))
write("bad-q2-face-lightmap.bsp", poke(q2, Q2(6) + 16, "<i", 3))
write("bad-q2-leafface.bsp", poke(q2, Q2(9), "<H", 5))

# ---- BSPX --------------------------------------------------------------------------
bx = with_bspx(sunlit, [(b"RGBLIGHTING", b"\x10\x20\x30" * 8)])
end = (max(o + l for o, l in lumps(sunlit)) + 3) & ~3
write("bad-bspx-lump-past-end.bsp", poke(bx, end + 8 + 24, "<I", 0xfffffff0))
write("bad-bspx-count-huge.bsp", poke(bx, end + 4, "<I", 0x10000))
write("bad-bspx-dir-truncated.bsp", poke(bx, end + 4, "<I", 40))

total = sum(os.path.getsize(os.path.join(d, n)) for n in os.listdir(d))
print("%d files, %d bytes in %s" % (len(os.listdir(d)), total, d))
