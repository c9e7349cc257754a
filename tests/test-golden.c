/*
 * test-golden.c - a regression pin, not a truth: `radbake bake` on the
 * Cornell box, scenes/rooms and E1M1 must keep producing byte-identical
 * patches.csv, lightmap.hdr and report.json physics (stats, parameters but
 * threads, result, energy) while the code around the pipeline is
 * restructured (issue 10). The physics themselves are checked against independent
 * truths elsewhere (test-rad.c, test-pathtrace.c, test-bake-cli.c); this
 * only says "nothing moved". A change meant to alter results updates the
 * digests below in the same commit and says why.
 *
 * The digests hold for the Embree tracer, the default where it is built
 * in; other builds skip (the BSP walk's hit order differs in the last bit).
 *
 * History: the default lightmaps changed once on purpose, when luxels got
 * their own direct light (issue 11); patches.csv did not, and
 * `--lighting patch` still gives the lightmap.hdr pinned before that
 * (golden_cornell_patch_lighting). The report.json pins moved with issue
 * 14 (scene.glb), patches.csv and lightmap.hdr did not: the report's
 * parameters gained "lightmap" (what the lightmap files hold), and the
 * luxel phase now lights the luxels of materials that reflect nothing
 * too (E1M1's sky), for the irradiance atlas, so its samples and rays
 * count them; their radiance is Ke as before. The default lightmaps moved
 * again when the final gather went to nodes two luxels apart (luxel.h),
 * and the report.json pins with them, which also gained
 * parameters.vis_adapt and lighting.gather_nodes/gathered_self;
 * patches.csv and the patch lighting's lightmap.hdr did not (vis_adapt is
 * off for OBJ and .map bakes). The report.json pins moved once more when
 * its parameters gained "adaptive" (0 here: uniform patches, refine.h);
 * nothing else in them did. The rooms' and E1M1's default lightmaps moved
 * by a few grazing rays when the final gather went to 16-wide packets
 * (trace_first_hit_many): Embree's packet traversal decides a ray along
 * an edge unlike its single-ray one (3 bytes of rooms' lightmap.hdr, by 1;
 * face_mean_rms in the last digit); Cornell's did not move. The three
 * report.json pins then moved for lighting.rays alone, when a luxel the
 * gather lights whole stopped tracing the patch kernel's rays (it only
 * checks that one patch sees it, lightmap_luxel_sees_patch); every
 * lightmap stayed. They moved again when the parameters gained
 * "overshoot" (0 here: .obj and .map bakes solve plainly by default);
 * filtering that line out gives the pins of before. E1M1's lightmap moved
 * by 3 bytes of lightmap.hdr when batches of fewer than 8 occlusion rays
 * went to Embree one by one instead of as a packet (TRACE_EMBREE_FEW):
 * again a grazing ray decided the other way; nothing else moved. E1M1's
 * three pins moved when a .map bake began to overshoot by default (to
 * 5e-4, bake_default_threshold): with --no-overshoot the same options
 * still give the patches.csv and lightmap.hdr pinned before. They moved
 * again when a .map bake took the light step's rays by form factor
 * (vis_adapt 0.01, bake_default_vis_adapt): with --vis-adapt off the same
 * options still give all three pins of before. The Cornell box's and
 * E1M1's default lightmaps (and their report.json pins) moved when the
 * final gather began to sample its hot patches on their own area
 * (luxel.h, LUXEL_HOT); patches.csv did not, and with no patch hot (the
 * rooms; LUXEL_HOT set past any patch) every pin of before holds.
 * The rooms' and E1M1's report.json pins moved when the PVS's flow began
 * to stop chains with few portals left unseen (pvs.h, PVS_FEW): more
 * leaves seen, so more rays (stats.pvs_mean_visible_leaves, result.rays,
 * lighting.rays); the pairs it adds see nothing, and patches.csv and
 * lightmap.hdr kept their bytes. With PVS_FEW_PORTALS set past their
 * portal counts every pin of before holds. E1M1's lightmap.hdr and
 * report.json pins moved when a Quake level's final gather went to 14 x
 * 14 rays (bake_default_gather, LUXEL_GATHER_QUAKE); with --gather 16 the
 * same options give the lightmap.hdr pinned before.
 */
#include "sha256.h"
#include "test.h"
#include "trace.h"

#include <string.h>

static void hex_of(const void *p, size_t n, char hex[65])
{
    uint8_t d[32];
    sha256(p, n, d);
    for (int i = 0; i < 32; i++)
        snprintf(hex + 2 * i, 3, "%02x", d[i]);
}

/* report.json from "stats" up to "time", the "threads" line left out (the
 * result is the same for any thread count; the report records the count). */
static char *report_physics(const char *json)
{
    const char *a = strstr(json, "\"stats\"");
    const char *b = strstr(json, "\"time\"");
    ASSERT(a && b && b > a);
    char *out = malloc((size_t)(b - a) + 1);
    size_t n = 0;
    for (const char *p = a; p < b;) {
        const char *eol = memchr(p, '\n', (size_t)(b - p));
        const char *end = eol ? eol + 1 : b;
        char line[512];
        snprintf(line, sizeof line, "%.*s", (int)(end - p), p);
        if (!strstr(line, "\"threads\"")) {
            memcpy(out + n, p, (size_t)(end - p));
            n += (size_t)(end - p);
        }
        p = end;
    }
    out[n] = 0;
    return out;
}

/* 1 (and the digests printed) if dir/name's digest -- of its physics
 * part for report.json -- is not want. */
static int digest_differs(const char *scene, const char *dir, const char *name, int physics, const char *want)
{
    char path[1200], hex[65];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    size_t n;
    char *b = test_read_file(path, &n);
    ASSERT(b);
    char *part = physics ? report_physics(b) : NULL;
    hex_of(part ? part : b, part ? strlen(part) : n, hex);
    int bad = strcmp(hex, want) != 0;
    if (bad)
        fprintf(stderr, "%s: %s%s digest %s, pinned %s\n%s", scene, name, physics ? " physics" : "", hex, want,
                part ? part : "");
    free(part);
    free(b);
    return bad;
}

static void golden(const char *scene, const char *opts, const char *csv_hex, const char *hdr_hex,
                   const char *phys_hex)
{
    if (trace_default_backend() != TRACE_EMBREE) {
        fprintf(stderr, "skipped: the digests are for the Embree tracer, not built in\n");
        return;
    }
    char dir[1024], cmd[8192];
    snprintf(dir, sizeof dir, "%s/out", test_tmpdir());
    snprintf(cmd, sizeof cmd, "%s bake '%s' -o '%s' --quiet %s", test_bin("radbake"), test_path(scene), dir, opts);
    char *out = NULL;
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    free(out);

    int bad = digest_differs(scene, dir, "patches.csv", 0, csv_hex);
    bad |= digest_differs(scene, dir, "lightmap.hdr", 0, hdr_hex);
    bad |= digest_differs(scene, dir, "report.json", 1, phys_hex);
    ASSERT(!bad);
}

TEST(golden_cornell_default)
{
    golden("scenes/cornell/CornellBox-Original.obj", "", 
           "6ae03fd105382169f1a936904b288588ffc9b60b543d4d651d05a27b4bc44d03",
           "b50edbb72c3039434dc7cae9ac56db6e17587d1b993e0d1e1e1e9f12df292a69",
           "144d91668b243cb30243634500a882b26998c82f16b44c27a15f677d47a0afee");
}

TEST(golden_rooms_default)
{
    golden("scenes/rooms/rooms.obj", "", 
           "16d5d7f7da9df522c5ca390b15639edbf6bc066ff3c3ac6ffaf64b0a2733acd3",
           "0b0d06c413572187754fcd57f09b384c564054192485ba0457eb72f79412403d",
           "8b5e22f6ab368d70eb5daea0ba4e7e270d2aa42895e309cee2e5ccc14b4f3ff7");
}

/* E1M1 at its default patches, the first 8 iterations (the whole bake is
 * 23) and 48-unit luxels: fast under the sanitizers, and still through
 * every phase. */
TEST(golden_e1m1_default)
{
    char opts[1200];
    snprintf(opts, sizeof opts, "--materials '%s' --max-iterations 8 --luxel-size 48",
             test_path("scenes/quake/quake.mat"));
    golden("scenes/quake/E1M1-edited-ents.map", opts, 
           "b8244e0766dba337f8d2e236443e295c8deffd3a1af87543a348f7b6a9cb6d29",
           "3719a275c98d99b9416523bdde37c89e18c15588b8b2e488f2e43fc610b0b028",
           "59aabf673d001017995da5674d7b797f6ff9034da4381cafa23e2e6b1b9ed496");
}

/* The patch lighting of before the luxel phase, bit for bit: the same
 * patches.csv and lightmap.hdr as the first pin of this file. */
TEST(golden_cornell_patch_lighting)
{
    golden("scenes/cornell/CornellBox-Original.obj", "--lighting patch",
           "6ae03fd105382169f1a936904b288588ffc9b60b543d4d651d05a27b4bc44d03",
           "7bdd27e198cf838c9546a4b3f6e34dd1beb3fd096ab00fb581707d0e73b0f7aa",
           "f7a1820031f7777f77c11e4027aab32f16cd5ae0c6f5d412e4596e4f6a253b74");
}
