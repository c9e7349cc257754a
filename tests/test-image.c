/*
 * test-image.c - the image files against independent truths: the RGBE
 * header and flat pixels decoded by hand here, a write/read round trip
 * within RGBE precision, PNGs read back by libpng's own reader (and
 * libpng's RGB, RGBA, grey and 16-bit interlaced PNGs by ours), the tone
 * curve against its formula (monotonic, exposure = doubling), and failed
 * writes that name the path and leave no file behind.
 */
#include "fixtures.h"
#include "image.h"
#include "test.h"

#include <dirent.h>
#include <png.h>
#include <setjmp.h>
#include <string.h>
#include <sys/stat.h>

static unsigned test__lcg(unsigned *s)
{
    *s = *s * 1664525u + 1013904223u;
    return *s >> 8;
}

/* A test image with a wide dynamic range, zeros, pure colours and runs. */
static image_t *make_image(int w, int h, unsigned seed)
{
    image_t *im = image_new(w, h);
    ASSERT(im);
    unsigned s = seed;
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            float *p = image_at(im, x, y);
            if (y == 1) { /* a constant row: long runs */
                p[0] = 0.25f, p[1] = 0.5f, p[2] = 1.0f;
                continue;
            }
            for (int k = 0; k < 3; k++) {
                double e = (double)(test__lcg(&s) % 2000) / 2000.0 * 14 - 7; /* 2^-7 .. 2^7 */
                p[k] = (float)exp2(e);
            }
            if ((x + y) % 7 == 0)
                p[1] = 0; /* a zero channel */
            if ((x + y) % 11 == 0)
                p[0] = p[1] = p[2] = 0;
        }
    return im;
}

static void check_roundtrip(const image_t *a, const image_t *b)
{
    ASSERT_EQ(a->w, b->w);
    ASSERT_EQ(a->h, b->h);
    for (int y = 0; y < a->h; y++)
        for (int x = 0; x < a->w; x++) {
            const float *p = image_at(a, x, y), *q = image_at(b, x, y);
            double m = fmax(p[0], fmax(p[1], p[2]));
            for (int k = 0; k < 3; k++)
                ASSERT(fabs(p[k] - q[k]) <= m / 256.0 * (1 + 1e-6));
        }
}

/* Offset just past the "-Y h +X w\n" line, checking the header on the way
 * (written from the Radiance file format description, not from image.c). */
static long check_header(const unsigned char *d, long len, int w, int h)
{
    ASSERT(len > 11 && memcmp(d, "#?RADIANCE\n", 11) == 0);
    const char *blank = strstr((const char *)d, "\n\n");
    ASSERT(blank);
    /* FORMAT= must be in the header part, before the blank line. */
    const char *fmt = strstr((const char *)d, "\nFORMAT=32-bit_rle_rgbe\n");
    ASSERT(fmt && fmt < blank);
    char want[64];
    snprintf(want, sizeof want, "-Y %d +X %d\n", h, w);
    ASSERT(strncmp(blank + 2, want, strlen(want)) == 0);
    return (long)(blank + 2 - (const char *)d) + (long)strlen(want);
}

TEST(image_hdr_flat_decoded_by_hand)
{
    /* Width 5 is below the RLE minimum (8): flat 4-byte pixels. */
    image_t *im = make_image(5, 3, 7);
    char path[512];
    snprintf(path, sizeof path, "%s/flat.hdr", test_tmpdir());
    ASSERT(image_write_hdr(im, path, NULL) == 0);
    size_t n;
    unsigned char *d = (unsigned char *)fx_slurp(path, &n);
    long len = (long)n;
    long off = check_header(d, len, 5, 3);
    ASSERT_EQ(len - off, 5 * 3 * 4);
    for (int i = 0; i < 15; i++) {
        const unsigned char *q = d + off + i * 4;
        const float *p = im->px + i * 3;
        double m = fmax(p[0], fmax(p[1], p[2]));
        if (m == 0) {
            ASSERT_EQ(q[3], 0);
            continue;
        }
        /* The exponent byte is e + 128 with m in [2^(e-1), 2^e). */
        double e = q[3] - 128.0;
        ASSERT(m >= ldexp(1, (int)e - 1) && m < ldexp(1, (int)e));
        for (int k = 0; k < 3; k++) {
            double v = (q[k] + 0.5) * ldexp(1, (int)e - 8);
            ASSERT(fabs(v - p[k]) <= m / 256.0);
        }
    }
    image_t *back = image_read_hdr(path, NULL);
    ASSERT(back);
    check_roundtrip(im, back);
    image_free(back);
    free(d);
    image_free(im);
}

TEST(image_hdr_rle_roundtrip)
{
    int sizes[][2] = {{8, 2}, {37, 5}, {300, 4}, {1, 1}, {7, 9}};
    for (int i = 0; i < (int)RB_COUNTOF(sizes); i++) {
        image_t *im = make_image(sizes[i][0], sizes[i][1], (unsigned)i + 1);
        char path[512];
        snprintf(path, sizeof path, "%s/rt%d.hdr", test_tmpdir(), i);
        ASSERT(image_write_hdr(im, path, NULL) == 0);
        size_t n;
        unsigned char *d = (unsigned char *)fx_slurp(path, &n);
        long len = (long)n;
        long off = check_header(d, len, im->w, im->h);
        if (im->w >= 8) {
            /* A new-style RLE scanline starts 2 2 hi(w) lo(w). */
            ASSERT(d[off] == 2 && d[off + 1] == 2);
            ASSERT_EQ(d[off + 2] * 256 + d[off + 3], im->w);
        }
        free(d);
        image_t *back = image_read_hdr(path, NULL);
        ASSERT(back);
        check_roundtrip(im, back);
        image_free(back);
        image_free(im);
    }
    /* A constant image compresses: far fewer bytes than flat. */
    image_t *c = image_new(256, 64);
    for (int i = 0; i < 256 * 64 * 3; i++)
        c->px[i] = 0.75f;
    char path[512];
    snprintf(path, sizeof path, "%s/const.hdr", test_tmpdir());
    ASSERT(image_write_hdr(c, path, NULL) == 0);
    struct stat st;
    ASSERT(stat(path, &st) == 0);
    ASSERT(st.st_size < 256 * 64 * 4 / 10);
    image_t *back = image_read_hdr(path, NULL);
    ASSERT(back);
    check_roundtrip(c, back);
    image_free(back);
    image_free(c);
}

TEST(image_hdr_reader_rejects_bad_files)
{
    char path[512];
    snprintf(path, sizeof path, "%s/bad.hdr", test_tmpdir());
#define BAD(lit) {lit, sizeof lit - 1}
    struct { const char *d; size_t n; } bad[] = {
        BAD("P6\n1 1\n255\n"),                                        /* not Radiance */
        BAD("#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n\1\1\1\1"), /* other format */
        BAD("#?RADIANCE\n\n+X 1 -Y 1\n\1\1\1\1"),                     /* orientation */
        BAD("#?RADIANCE\n\n-Y 2 +X 1\n\1\1\1\1"),                     /* truncated */
        BAD("#?RADIANCE\n\n-Y 1 +X 8\n\2\2\0\10\377\1"),              /* truncated RLE */
        BAD("#?RADIANCE\n\n-Y 1 +X 8\n\2\2\0\10\0"),                  /* zero count */
        BAD("#?RADIANCE\n\n-Y 0 +X 4\n"),                             /* empty */
        BAD("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n"),                   /* no resolution */
    };
#undef BAD
    for (int i = 0; i < (int)RB_COUNTOF(bad); i++) {
        FILE *f = fopen(path, "wb");
        fwrite(bad[i].d, 1, bad[i].n, f);
        fclose(f);
        rb_err_t err = {{0}};
        ASSERT(image_read_hdr(path, &err) == NULL);
        ASSERT(strstr(err.msg, path));
    }
    rb_err_t err = {{0}};
    ASSERT(image_read_hdr("/nonexistent/x.hdr", &err) == NULL);
    ASSERT(strstr(err.msg, "/nonexistent/x.hdr"));
}

/* The curve, written again from its definition in image.h. */
static double ref_curve(double radiance, double stops)
{
    double x = radiance * pow(2.0, stops);
    if (!(x > 0))
        return 0;
    double y = x / (1 + x);
    return y <= 0.0031308 ? 12.92 * y : 1.055 * pow(y, 1 / 2.4) - 0.055;
}

TEST(image_tonemap_curve)
{
    ASSERT(image_tonemap(0, 0) == 0);
    ASSERT(image_tonemap(-1, 0) == 0);
    ASSERT(image_tonemap(NAN, 0) == 0);
    ASSERT(image_tonemap(INFINITY, 0) <= 1.0 + 1e-12);
    ASSERT_EQ(image_tonemap8(1e30, 0), 255);
    /* Radiance 1 at exposure 0 is Reinhard 0.5: sRGB(0.5) = 0.7354 -> 188. */
    ASSERT_EQ(image_tonemap8(1.0, 0), 188);
    double prev = -1;
    int prev8 = -1;
    for (int i = 0; i <= 4000; i++) {
        double r = pow(10, -5 + i * 0.0025); /* 1e-5 .. 1e5 */
        double v = image_tonemap(r, 0);
        ASSERT(v > prev); /* strictly increasing */
        ASSERT(v >= 0 && v < 1);
        ASSERT(image_tonemap8(r, 0) >= prev8);
        prev = v;
        prev8 = image_tonemap8(r, 0);
        ASSERT_NEAR(v, ref_curve(r, 0), 1e-12);
        /* One stop of exposure doubles the linear value before the curve. */
        ASSERT_NEAR(image_tonemap(r, 1), image_tonemap(2 * r, 0), 1e-12);
        ASSERT_NEAR(image_tonemap(r, -2), image_tonemap(r / 4, 0), 1e-12);
        ASSERT_NEAR(image_tonemap(r, 1.5), ref_curve(r, 1.5), 1e-12);
    }
}

TEST(image_png_read_back_by_libpng)
{
    int w = 13, h = 7;
    image_t *im = image_new(w, h);
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            float *p = image_at(im, x, y);
            p[0] = (float)(x * 0.3);
            p[1] = (float)(y * 0.5);
            p[2] = (float)((x + y) * 0.01);
        }
    char path[512];
    snprintf(path, sizeof path, "%s/t.png", test_tmpdir());
    for (int stops = -1; stops <= 2; stops++) {
        ASSERT(image_write_png(im, path, stops, NULL) == 0);
        png_image pi;
        memset(&pi, 0, sizeof pi);
        pi.version = PNG_IMAGE_VERSION;
        ASSERT(png_image_begin_read_from_file(&pi, path));
        ASSERT_EQ(pi.width, (unsigned)w);
        ASSERT_EQ(pi.height, (unsigned)h);
        pi.format = PNG_FORMAT_RGB;
        unsigned char *buf = malloc(PNG_IMAGE_SIZE(pi));
        ASSERT(png_image_finish_read(&pi, NULL, buf, 0, NULL));
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++)
                for (int k = 0; k < 3; k++) {
                    double want = ref_curve(image_at(im, x, y)[k], stops) * 255;
                    ASSERT(fabs(buf[(y * w + x) * 3 + k] - want) <= 0.5 + 1e-9);
                }
        free(buf);
        png_image_free(&pi);
    }
    image_free(im);
}

/* image_read_png against libpng's own writer: 8-bit RGB as written by
 * image_write_png (each byte / 255 back), RGBA (alpha dropped), grey and
 * 16-bit converted, interlaced rows in order; and the failures. */
static void write_png_raw(const char *path, int w, int h, png_uint_32 format, const void *bytes)
{
    png_image pi;
    memset(&pi, 0, sizeof pi);
    pi.version = PNG_IMAGE_VERSION;
    pi.width = (png_uint_32)w;
    pi.height = (png_uint_32)h;
    pi.format = format;
    ASSERT(png_image_write_to_file(&pi, path, 0, bytes, 0, NULL));
}

TEST(image_png_read)
{
    int w = 13, h = 7;
    char path[512];
    snprintf(path, sizeof path, "%s/r.png", test_tmpdir());
    /* Ours: the bytes are the tone curve's. */
    image_t *im = make_image(w, h, 5);
    ASSERT(image_write_png(im, path, 0.5, NULL) == 0);
    rb_err_t err = {{0}};
    image_t *back = image_read_png(path, &err);
    ASSERT(back && back->w == w && back->h == h);
    for (int i = 0; i < w * h * 3; i++)
        ASSERT(back->px[i] == (float)(image_tonemap8(im->px[i], 0.5) / 255.0));
    image_free(back);
    image_free(im);
    /* RGBA: alpha dropped, colour bytes as they are (no compositing). */
    unsigned char rgba[13 * 7 * 4], grey[13 * 7];
    for (int i = 0; i < w * h; i++) {
        rgba[4 * i] = (unsigned char)i, rgba[4 * i + 1] = (unsigned char)(3 * i), rgba[4 * i + 2] = 255;
        rgba[4 * i + 3] = (unsigned char)(i * 7 % 256);
        grey[i] = (unsigned char)(255 - i);
    }
    write_png_raw(path, w, h, PNG_FORMAT_RGBA, rgba);
    ASSERT((back = image_read_png(path, &err)));
    for (int i = 0; i < w * h; i++)
        for (int k = 0; k < 3; k++)
            ASSERT(back->px[3 * i + k] == (float)(rgba[4 * i + k] / 255.0));
    image_free(back);
    /* Grey: three equal channels. */
    write_png_raw(path, w, h, PNG_FORMAT_GRAY, grey);
    ASSERT((back = image_read_png(path, &err)));
    for (int i = 0; i < w * h; i++)
        for (int k = 0; k < 3; k++)
            ASSERT(back->px[3 * i + k] == (float)(grey[i] / 255.0));
    image_free(back);
    /* Interlaced 16-bit RGB (libpng's full writer): the high bytes, rows in order. */
    FILE *f = fopen(path, "wb");
    ASSERT(f);
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png_create_info_struct(png);
    ASSERT(png && info && !setjmp(png_jmpbuf(png)));
    png_init_io(png, f);
    png_set_IHDR(png, info, (png_uint_32)w, (png_uint_32)h, 16, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_ADAM7,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_write_info(png, info);
    static unsigned char rows16[7][13 * 6];
    png_bytep rp[7];
    for (int y = 0; y < h; y++) {
        for (int x = 0; x < w * 3; x++)
            rows16[y][2 * x] = (unsigned char)(y * 30 + x), rows16[y][2 * x + 1] = 0xAB;
        rp[y] = rows16[y];
    }
    png_write_image(png, rp);
    png_write_end(png, info);
    png_destroy_write_struct(&png, &info);
    ASSERT(fclose(f) == 0);
    ASSERT((back = image_read_png(path, &err)));
    ASSERT(back->w == w && back->h == h);
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w * 3; x++)
            ASSERT(fabs(image_at(back, 0, y)[x] * 255 - rows16[y][2 * x]) <= 1); /* 16 -> 8 bits may round */
    image_free(back);
    /* Failures: missing (RB_EIO), not a PNG, truncated (RB_EPARSE); each names the path. */
    snprintf(path, sizeof path, "%s/none.png", test_tmpdir());
    ASSERT(image_read_png(path, &err) == NULL && err.code == RB_EIO && strstr(err.msg, path));
    snprintf(path, sizeof path, "%s/text.png", test_tmpdir());
    f = fopen(path, "w");
    ASSERT(f && fputs("not a png at all\n", f) >= 0 && fclose(f) == 0);
    ASSERT(image_read_png(path, &err) == NULL && err.code == RB_EPARSE && strstr(err.msg, "not a PNG"));
    char full[512];
    snprintf(full, sizeof full, "%s/r.png", test_tmpdir());
    size_t len;
    char *bytes = fx_slurp(full, &len);
    snprintf(path, sizeof path, "%s/cut.png", test_tmpdir());
    f = fopen(path, "wb");
    ASSERT(f && fwrite(bytes, 1, len / 2, f) == len / 2 && fclose(f) == 0);
    free(bytes);
    memset(&err, 0, sizeof err);
    ASSERT(image_read_png(path, &err) == NULL && err.code == RB_EPARSE && strstr(err.msg, path));
}

TEST(image_unwritable_paths)
{
    image_t *im = make_image(16, 4, 3);
    char path[600], dir[512];
    /* A directory that does not exist. */
    snprintf(path, sizeof path, "%s/missing/out.hdr", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT_EQ(image_write_hdr(im, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    memset(&err, 0, sizeof err);
    snprintf(path, sizeof path, "%s/missing/out.png", test_tmpdir());
    ASSERT_EQ(image_write_png(im, path, 0, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    /* The final name is a directory: everything is written, the rename
     * fails, and the temporary must not be left behind. */
    snprintf(dir, sizeof dir, "%s/sub", test_tmpdir());
    ASSERT(mkdir(dir, 0755) == 0);
    snprintf(path, sizeof path, "%s/taken", dir);
    ASSERT(mkdir(path, 0755) == 0);
    memset(&err, 0, sizeof err);
    ASSERT_EQ(image_write_hdr(im, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    memset(&err, 0, sizeof err);
    ASSERT_EQ(image_write_png(im, path, 0, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    ASSERT_EQ(fx_count_entries(dir), 1);
    image_free(im);
}
