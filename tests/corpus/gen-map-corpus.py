#!/usr/bin/env python3
"""Write tests/corpus/map: seeds for the .map loader's fuzzer and for
TEST(map_corpus) -- valid levels in each format (standard, Valve 220,
Quake 2 fields, Quake 3 blocks skipped), a leaking room, and one file per
kind of malformed input. Run from the project root:
python3 tests/corpus/gen-map-corpus.py"""
import os

d = os.path.join("tests", "corpus", "map")
os.makedirs(d, exist_ok=True)

def write(name, text):
    with open(os.path.join(d, name), "w") as f:
        f.write(text)

def box(lo, hi, tex="wall", fmt="std"):
    out = "{\n"
    for a in range(3):
        for side in (0, 1):
            q = list(lo)
            if side:
                q[a] = hi[a]
            u = [0, 0, 0]; v = [0, 0, 0]
            u[(a + 1) % 3] = 16; v[(a + 2) % 3] = 16
            if not side:
                u, v = v, u
            p0 = [q[i] + u[i] for i in range(3)]
            p2 = [q[i] + v[i] for i in range(3)]
            pts = "( %g %g %g ) ( %g %g %g ) ( %g %g %g )" % tuple(p0 + q + p2)
            if fmt == "valve":
                out += "%s %s [ 1 0 0 0 ] [ 0 -1 0 0 ] 0 1 1\n" % (pts, tex)
            elif fmt == "q2":
                out += "%s %s 0 0 0 1 1 0 0 0\n" % (pts, tex)
            else:
                out += "%s %s 0 0 0 1 1\n" % (pts, tex)
    return out + "}\n"

def room(lo, hi, w=16, fmt="std", hole=False):
    L = [c - w for c in lo]; H = [c + w for c in hi]
    s = box(L, [H[0], H[1], lo[2]], "floor", fmt)
    s += box([L[0], L[1], hi[2]], H, "ceiling", fmt)
    s += box([L[0], L[1], lo[2]], [H[0], lo[1], hi[2]], "wall", fmt)
    s += box([L[0], hi[1], lo[2]], [H[0], H[1], hi[2]], "wall", fmt)
    s += box([L[0], lo[1], lo[2]], [lo[0], hi[1], hi[2]], "wall", fmt)
    if hole:
        my = (lo[1] + hi[1]) / 2
        s += box([hi[0], lo[1], lo[2]], [H[0], my - 32, hi[2]], "wall", fmt)
        s += box([hi[0], my + 32, lo[2]], [H[0], hi[1], hi[2]], "wall", fmt)
    else:
        s += box([hi[0], lo[1], lo[2]], [H[0], hi[1], hi[2]], "wall", fmt)
    return s

LIGHT = '{\n"classname" "light"\n"origin" "64 64 64"\n"light" "200"\n}\n'
R = ([0, 0, 0], [128, 128, 128])
write("ok-room-standard.map", '// Game: Quake\n{\n"classname" "worldspawn"\n' + room(*R) + "}\n" + LIGHT)
write("ok-room-valve220.map", '{\n"classname" "worldspawn"\n"mapversion" "220"\n' + room(*R, fmt="valve") + "}\n" + LIGHT)
write("ok-room-quake2.map", '{\n"classname" "worldspawn"\n' + room(*R, fmt="q2") + "}\n" + LIGHT)
write("ok-room-leak-hole.map", '{\n"classname" "worldspawn"\n' + room(*R, hole=True) + "}\n" + LIGHT)
write("ok-room-q3-blocks.map", '{\n"classname" "worldspawn"\n' + room(*R) +
      "{\nbrushDef\n{\n( 0 0 1 0 ) ( ( 1 0 0 ) ( 0 1 0 ) ) tex 0 0 0\n}\n}\n"
      "{\npatchDef2\n{\ntex\n( 3 3 0 0 0 )\n(\n( ( 0 0 0 0 0 ) )\n)\n}\n}\n}\n" + LIGHT)
write("ok-room-door-entity.map", '{\n"classname" "worldspawn"\n' + room(*R) + '}\n{\n"classname" "func_door"\n' +
      box([32, 32, 0], [48, 48, 64], "door") + "}\n" + LIGHT)
write("ok-overlapping-brushes.map", '{\n"classname" "worldspawn"\n' + box([0, 0, 0], [64, 64, 64]) +
      box([32, 0, 0], [96, 64, 64]) + box([16, 16, 16], [48, 48, 48]) + "}\n")
write("ok-water-and-clip.map", '{\n"classname" "worldspawn"\n' + room(*R) + box([0, 0, 0], [128, 128, 32], "*water1") +
      box([0, 0, 0], [16, 16, 16], "clip") + "}\n" + LIGHT)
write("ok-spot-and-sun.map", '{\n"classname" "worldspawn"\n"_sunlight" "200"\n' + room(*R) +
      '}\n{\n"classname" "light_globe"\n"origin" "64 64 100"\n"mangle" "0 -90 0"\n"_cone" "30"\n"delay" "1"\n}\n')
write("ok-light-in-wall.map", '{\n"classname" "worldspawn"\n' + room(*R) +
      '}\n{\n"classname" "light"\n"origin" "-8 64 64"\n}\n')
write("ok-only-entities.map", '{\n"classname" "worldspawn"\n}\n' + LIGHT)
write("ok-open-brush.map", '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n}\n' +
      box([0, 0, 0], [8, 8, 8]) + "}\n")
write("ok-degenerate-plane.map", '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 1 1 ) ( 2 2 2 ) t 0 0 0 1 1\n'
      "( 0 0 0 ) ( 0 1 0 ) ( 0 0 1 ) t 0 0 0 1 1\n( 0 0 9 ) ( 1 0 9 ) ( 0 1 9 ) t 0 0 0 1 1\n}\n" + box([0, 0, 0], [8, 8, 8]) + "}\n")

BAD = {
    "bad-point-two-coords.map": '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 ) t 0 0 0 1 1\n}\n}\n',
    "bad-projection-short.map": '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0\n}\n}\n',
    "bad-unterminated-string.map": '{\n"classname" "worldspawn\n}\n',
    "bad-unclosed-entity.map": '{\n"classname" "worldspawn"\n',
    "bad-unclosed-brush.map": '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n',
    "bad-key-without-value.map": '{\n"classname"\n"worldspawn"\n}\n',
    "bad-coord-inf.map": '{\n"a" "b"\n{\n( 0 0 1e999 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n}\n}\n',
    "bad-coord-over-limit.map": '{\n"a" "b"\n{\n( 0 0 9e9 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n}\n}\n',
    "bad-valve-axis-short.map": '{\n"a" "b"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t [ 1 0 0 ] [ 0 1 0 0 ] 0 1 1\n}\n}\n',
    "bad-extra-close.map": '{\n"a" "b"\n}\n}\n',
    "bad-empty.map": "",
    "bad-trailing-junk.map": '{\n"a" "b"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1 junk\n}\n}\n',
    "bad-nul-byte.map": '{\n"a" "b"\n}\n\0{\n',
    "bad-q2-fields-partial.map": '{\n"a" "b"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1 0 0\n}\n}\n',
    "bad-texture-too-long.map": '{\n"a" "b"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) ' + "t" * 100 + ' 0 0 0 1 1\n}\n}\n',
    "bad-word-as-key.map": '{\nclassname "worldspawn"\n}\n',
    "bad-q3-block-unclosed.map": '{\n"a" "b"\n{\nbrushDef\n{\n( 0 0 1 0 )\n',
}
# 257 sides, one over the limit (planes tangent to a sphere, all valid).
import math
sides = ""
for i in range(257):
    a = 2 * math.pi * i / 257
    ca, sa = math.cos(a), math.sin(a)
    # three points on the plane x ca + y sa = 64, counter-clockwise seen from outside
    p1 = (64 * ca, 64 * sa, 0)
    p0 = (p1[0], p1[1], 16)
    p2 = (p1[0] - 16 * sa, p1[1] + 16 * ca, 0)
    sides += "( %g %g %g ) ( %g %g %g ) ( %g %g %g ) t 0 0 0 1 1\n" % (p0 + p1 + p2)
BAD["bad-brush-257-sides-over-limit.map"] = '{\n"classname" "worldspawn"\n{\n' + sides + "}\n}\n"
for k, v in BAD.items():
    write(k, v)
