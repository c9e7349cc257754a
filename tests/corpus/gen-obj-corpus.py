#!/usr/bin/env python3
"""Write the generated files of tests/corpus/obj (the ones too big or too
regular to type): a 100 KB line, a 5000-vertex face (over the 4096 limit),
a 4096-vertex face (at the limit) and a long non-convex comb.
Run from the project root: python3 tests/corpus/gen-obj-corpus.py"""
import math, os

d = os.path.join("tests", "corpus", "obj")

def write(name, text):
    with open(os.path.join(d, name), "w") as f:
        f.write(text)

# One comment line of 100 KB, then a valid triangle, then a 100 KB v line.
write("long-line-100k.obj",
      "#" + "x" * 100000 + "\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
      "v 1 1 1" + " 0" * 50000 + "\n")

# Faces by relative index (keeps the files small): n points on a circle.
def ngon(n):
    vs = "".join("v %.5g %.5g 0\n" % (math.cos(2 * math.pi * i / n),
                                     math.sin(2 * math.pi * i / n)) for i in range(n))
    return vs + "f " + " ".join(str(-n + i) for i in range(n)) + "\n"

write("face-5000-vertices-over-limit.obj", ngon(5000))
write("face-4096-vertices-at-limit.obj", ngon(4096))

# A comb: 200 teeth, 802 vertices, ~400 reflex corners (ear clipping
# stress); counter-clockwise seen from +z.
pts = [(0, 0), (400, 0)]
for i in reversed(range(200)):
    pts += [(2 * i + 2, 10), (2 * i + 1, 10), (2 * i + 1, 1), (2 * i, 1)]
write("comb-200-teeth.obj",
      "".join("v %d %d 0\n" % p for p in pts) +
      "f " + " ".join(str(i + 1) for i in range(len(pts))) + "\n")
