/*
 * image.c - float RGB images, Radiance RGBE and sRGB PNG files (image.h).
 *
 * RGBE: each pixel is three 8-bit mantissas sharing one 8-bit exponent
 * (Ward, "Real Pixels", Graphics Gems II). A channel c of a pixel whose
 * largest channel is m = f 2^e (f in [0.5, 1)) is stored as
 * floor(c / 2^e * 256) with exponent byte e + 128, and read back as
 * (byte + 0.5) 2^(e - 8), the way Radiance itself decodes: the error is at
 * most half a step of 2^(e - 8), i.e. below m / 256.
 *
 * Run-length scanlines ("new" RLE): the four bytes 2 2 hi(w) lo(w), then
 * for each of R, G, B, E in turn the w bytes of that component as packets:
 * a count byte above 128 is a run (count - 128 copies of the next byte), a
 * count byte in 1..128 is followed by that many literal bytes.
 */
#include "image.h"

#include <assert.h>
#include <errno.h>
#include <math.h>
#include <png.h>
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "outfile.h"

image_t *image_new(int w, int h)
{
    if (w < 1 || h < 1 || w > IMAGE_MAX_DIM || h > IMAGE_MAX_DIM)
        return NULL;
    image_t *im = rb_malloc(sizeof *im);
    im->w = w;
    im->h = h;
    im->px = rb_calloc((size_t)w * (size_t)h * 3, sizeof *im->px);
    return im;
}

void image_free(image_t *im)
{
    if (!im)
        return;
    free(im->px);
    free(im);
}

/* ---- tone mapping ---------------------------------------------------------- */

double image_tonemap(double radiance, double exposure_stops)
{
    if (!(radiance > 0)) /* negative, zero, NaN */
        return 0;
    double x = radiance * exp2(exposure_stops);
    double y = isinf(x) ? 1.0 : x / (1.0 + x);
    return y <= 0.0031308 ? 12.92 * y : 1.055 * pow(y, 1.0 / 2.4) - 0.055;
}

uint8_t image_tonemap8(double radiance, double exposure_stops)
{
    double v = image_tonemap(radiance, exposure_stops) * 255.0 + 0.5;
    return v >= 255 ? 255 : (uint8_t)v;
}

/* ---- RGBE ------------------------------------------------------------------ */

static void image__rgbe(const float *c, uint8_t out[4])
{
    double r = c[0] > 0 ? c[0] : 0, g = c[1] > 0 ? c[1] : 0, b = c[2] > 0 ? c[2] : 0;
    /* NaN compares false above, so it is already 0; clamp infinities. */
    r = fmin(r, 1e38);
    g = fmin(g, 1e38);
    b = fmin(b, 1e38);
    double m = fmax(r, fmax(g, b));
    int e;
    double f = frexp(m, &e);
    if (m < 1e-32 || e + 128 < 1) {
        memset(out, 0, 4);
        return;
    }
    double scale = f * 256.0 / m; /* = 256 / 2^e */
    out[0] = (uint8_t)fmin(255, r * scale);
    out[1] = (uint8_t)fmin(255, g * scale);
    out[2] = (uint8_t)fmin(255, b * scale);
    out[3] = (uint8_t)(e + 128);
}

static void image__unrgbe(const uint8_t in[4], float *c)
{
    if (in[3] == 0) {
        c[0] = c[1] = c[2] = 0;
        return;
    }
    double f = ldexp(1.0, (int)in[3] - (128 + 8));
    c[0] = (float)((in[0] + 0.5) * f);
    c[1] = (float)((in[1] + 0.5) * f);
    c[2] = (float)((in[2] + 0.5) * f);
}

/* One component's w bytes as RLE packets. */
static void image__rle(FILE *f, const uint8_t *d, int w)
{
    int i = 0;
    while (i < w) {
        /* Find the next run worth encoding (4 or more equal bytes). */
        int j = i, run = 0;
        while (j < w) {
            run = 1;
            while (j + run < w && run < 127 && d[j + run] == d[j])
                run++;
            if (run >= 4)
                break;
            j += run;
        }
        while (i < j) {
            int n = RB_MIN(128, j - i);
            fputc(n, f);
            fwrite(d + i, 1, (size_t)n, f);
            i += n;
        }
        if (j < w) {
            fputc(128 + run, f);
            fputc(d[j], f);
            i = j + run;
        }
    }
}

void image_write_hdr_stream(const image_t *im, FILE *f)
{
    fprintf(f, "#?RADIANCE\n# written by radbake\nFORMAT=32-bit_rle_rgbe\nEXPOSURE=1.0\n\n");
    fprintf(f, "-Y %d +X %d\n", im->h, im->w);
    int rle = im->w >= 8 && im->w <= 32767;
    uint8_t *line = rb_malloc((size_t)im->w * 4);
    uint8_t *comp = rb_malloc((size_t)im->w);
    for (int y = 0; y < im->h; y++) {
        for (int x = 0; x < im->w; x++)
            image__rgbe(image_at(im, x, y), line + (size_t)x * 4);
        if (!rle) {
            fwrite(line, 4, (size_t)im->w, f);
            continue;
        }
        uint8_t hdr[4] = {2, 2, (uint8_t)(im->w >> 8), (uint8_t)(im->w & 255)};
        fwrite(hdr, 1, 4, f);
        for (int k = 0; k < 4; k++) {
            for (int x = 0; x < im->w; x++)
                comp[x] = line[(size_t)x * 4 + (size_t)k];
            image__rle(f, comp, im->w);
        }
    }
    free(line);
    free(comp);
}

int image_write_hdr(const image_t *im, const char *path, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) < 0)
        return RB_EIO;
    image_write_hdr_stream(im, of.f);
    return outfile_commit(&of, err);
}

/* Read one header line (without the newline) into buf; -1 at EOF or if too
 * long. */
static int image__line(FILE *f, char *buf, int cap)
{
    int n = 0, c;
    while ((c = fgetc(f)) != EOF && c != '\n') {
        if (n + 1 >= cap)
            return -1;
        buf[n++] = (char)c;
    }
    if (c == EOF && n == 0)
        return -1;
    buf[n] = 0;
    return n;
}

static int image__read_line_rle(FILE *f, uint8_t *line, uint8_t *comp, int w)
{
    for (int k = 0; k < 4; k++) {
        int x = 0;
        while (x < w) {
            int c = fgetc(f);
            if (c == EOF || c == 0)
                return -1;
            if (c > 128) {
                int n = c - 128, v = fgetc(f);
                if (v == EOF || x + n > w)
                    return -1;
                memset(comp + x, v, (size_t)n);
                x += n;
            } else {
                if (x + c > w || fread(comp + x, 1, (size_t)c, f) != (size_t)c)
                    return -1;
                x += c;
            }
        }
        for (x = 0; x < w; x++)
            line[(size_t)x * 4 + (size_t)k] = comp[x];
    }
    return 0;
}

image_t *image_read_hdr(const char *path, rb_err_t *err)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        rb_err_set(err, RB_EIO, "%s: cannot open: %s", path, strerror(errno));
        return NULL;
    }
    char buf[512];
    image_t *im = NULL;
    uint8_t *line = NULL, *comp = NULL;
    if (image__line(f, buf, sizeof buf) < 0 || strncmp(buf, "#?", 2) != 0) {
        rb_err_set(err, RB_EPARSE, "%s: not a Radiance file (no #? signature)", path);
        goto fail;
    }
    for (;;) {
        int n = image__line(f, buf, sizeof buf);
        if (n < 0) {
            rb_err_set(err, RB_EPARSE, "%s: header ends before the resolution line", path);
            goto fail;
        }
        if (n == 0)
            break;
        if (strncmp(buf, "FORMAT=", 7) == 0 && strcmp(buf + 7, "32-bit_rle_rgbe") != 0) {
            rb_err_set(err, RB_EPARSE, "%s: unsupported format '%s'", path, buf + 7);
            goto fail;
        }
    }
    int w, h;
    char tail;
    if (image__line(f, buf, sizeof buf) < 0 || sscanf(buf, "-Y %d +X %d%c", &h, &w, &tail) != 2) {
        rb_err_set(err, RB_EPARSE, "%s: resolution line must be '-Y H +X W'", path);
        goto fail;
    }
    im = image_new(w, h);
    if (!im) {
        rb_err_set(err, RB_ELIMIT, "%s: bad size %dx%d (limit %d)", path, w, h, IMAGE_MAX_DIM);
        goto fail;
    }
    line = rb_malloc((size_t)w * 4);
    comp = rb_malloc((size_t)w);
    for (int y = 0; y < h; y++) {
        uint8_t q[4];
        if (fread(q, 1, 4, f) != 4) {
            rb_err_set(err, RB_EPARSE, "%s: truncated at scanline %d", path, y);
            goto fail;
        }
        if (w >= 8 && w <= 32767 && q[0] == 2 && q[1] == 2 && !(q[2] & 0x80)) {
            if (((q[2] << 8) | q[3]) != w || image__read_line_rle(f, line, comp, w) < 0) {
                rb_err_set(err, RB_EPARSE, "%s: bad run-length scanline %d", path, y);
                goto fail;
            }
        } else {
            memcpy(line, q, 4);
            if (w > 1 && fread(line + 4, 4, (size_t)w - 1, f) != (size_t)w - 1) {
                rb_err_set(err, RB_EPARSE, "%s: truncated at scanline %d", path, y);
                goto fail;
            }
        }
        for (int x = 0; x < w; x++)
            image__unrgbe(line + (size_t)x * 4, image_at(im, x, y));
    }
    free(line);
    free(comp);
    fclose(f);
    return im;
fail:
    free(line);
    free(comp);
    image_free(im);
    fclose(f);
    return NULL;
}

/* ---- PNG ------------------------------------------------------------------- */

typedef struct image_png_err {
    char msg[200];
} image_png_err_t;

static void image__png_error(png_structp png, png_const_charp msg)
{
    image_png_err_t *pe = png_get_error_ptr(png);
    snprintf(pe->msg, sizeof pe->msg, "%s", msg);
    png_longjmp(png, 1);
}

static void image__png_warning(png_structp png, png_const_charp msg)
{
    (void)png;
    (void)msg;
}

int image_write_png_stream(const image_t *im, FILE *f, double exposure_stops, const char *what, rb_err_t *err)
{
    /* Convert first, so that nothing allocated by us crosses the longjmp. */
    size_t stride = (size_t)im->w * 3;
    uint8_t *bytes = rb_malloc(stride * (size_t)im->h);
    for (size_t i = 0; i < stride * (size_t)im->h; i++)
        bytes[i] = image_tonemap8(im->px[i], exposure_stops);

    image_png_err_t pe = {{0}};
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &pe, image__png_error,
                                              image__png_warning);
    png_infop info = png ? png_create_info_struct(png) : NULL;
    if (!info) {
        png_destroy_write_struct(&png, NULL);
        free(bytes);
        return rb_err_set(err, RB_EIO, "%s: libpng initialisation failed", what);
    }
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        free(bytes);
        return rb_err_set(err, RB_EIO, "%s: cannot write PNG: %s", what, pe.msg);
    }
    png_init_io(png, f);
    png_set_IHDR(png, info, (png_uint_32)im->w, (png_uint_32)im->h, 8, PNG_COLOR_TYPE_RGB,
                 PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_set_sRGB_gAMA_and_cHRM(png, info, PNG_sRGB_INTENT_PERCEPTUAL);
    png_write_info(png, info);
    for (int y = 0; y < im->h; y++)
        png_write_row(png, bytes + stride * (size_t)y);
    png_write_end(png, info);
    png_destroy_write_struct(&png, &info);
    free(bytes);
    return 0;
}

/* The reader's allocations, reached through a volatile pointer after a
 * longjmp (locals changed after setjmp would be indeterminate there). */
typedef struct image_png_read {
    FILE *f;
    uint8_t *bytes;   /* all rows: png_read_image handles interlacing */
    png_bytep *rows;
    image_t *im;
} image_png_read_t;

image_t *image_read_png(const char *path, rb_err_t *err)
{
    image_png_read_t r = {0};
    r.f = fopen(path, "rb");
    if (!r.f) {
        rb_err_set(err, RB_EIO, "%s: cannot open: %s", path, strerror(errno));
        return NULL;
    }
    uint8_t sig[8];
    if (fread(sig, 1, sizeof sig, r.f) != sizeof sig || png_sig_cmp(sig, 0, sizeof sig) != 0) {
        fclose(r.f);
        rb_err_set(err, RB_EPARSE, "%s: not a PNG file (no PNG signature)", path);
        return NULL;
    }
    image_png_err_t pe = {{0}};
    png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &pe, image__png_error, image__png_warning);
    png_infop info = png ? png_create_info_struct(png) : NULL;
    if (!info) {
        png_destroy_read_struct(&png, NULL, NULL);
        fclose(r.f);
        rb_err_set(err, RB_EIO, "%s: libpng initialisation failed", path);
        return NULL;
    }
    image_png_read_t *volatile rp = &r;
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_read_struct(&png, &info, NULL);
        free(rp->rows);
        free(rp->bytes);
        image_free(rp->im);
        fclose(rp->f);
        rb_err_set(err, RB_EPARSE, "%s: bad PNG: %s", path, pe.msg);
        return NULL;
    }
    png_init_io(png, r.f);
    png_set_sig_bytes(png, sizeof sig);
    png_read_info(png, info);
    png_uint_32 w = png_get_image_width(png, info), h = png_get_image_height(png, info);
    if (w < 1 || h < 1 || w > IMAGE_MAX_DIM || h > IMAGE_MAX_DIM) {
        png_destroy_read_struct(&png, &info, NULL);
        fclose(r.f);
        rb_err_set(err, RB_ELIMIT, "%s: %ux%u pixels, more than %d on a side", path, (unsigned)w, (unsigned)h,
                   IMAGE_MAX_DIM);
        return NULL;
    }
    /* Everything to 8-bit RGB. No gamma handling (png_set_gamma is never
     * called), so the byte stored is the byte in the file. */
    png_set_strip_16(png);
    png_set_packing(png);
    png_set_palette_to_rgb(png);
    png_set_expand_gray_1_2_4_to_8(png);
    png_set_gray_to_rgb(png);
    png_set_strip_alpha(png);
    (void)png_set_interlace_handling(png);
    png_read_update_info(png, info);
    size_t stride = png_get_rowbytes(png, info);
    assert(stride == (size_t)w * 3);
    rp->bytes = rb_malloc(stride * h);
    rp->rows = rb_malloc(sizeof *rp->rows * h);
    for (png_uint_32 y = 0; y < h; y++)
        rp->rows[y] = rp->bytes + stride * y;
    png_read_image(png, rp->rows);
    png_read_end(png, NULL);
    png_destroy_read_struct(&png, &info, NULL);
    image_t *im = image_new((int)w, (int)h);
    for (size_t i = 0; i < stride * h; i++)
        im->px[i] = (float)(r.bytes[i] / 255.0);
    free(r.rows);
    free(r.bytes);
    fclose(r.f);
    return im;
}

int image_write_png(const image_t *im, const char *path, double exposure_stops, rb_err_t *err)
{
    outfile_t of;
    if (outfile_open(&of, path, err) < 0)
        return RB_EIO;
    if (image_write_png_stream(im, of.f, exposure_stops, path, err) < 0) {
        outfile_abort(&of);
        return RB_EIO;
    }
    return outfile_commit(&of, err);
}
