/*
 * image.h - float RGB images and the two files a level designer opens:
 * Radiance RGBE (.hdr, linear radiance, lossless to 1/256) and 8-bit sRGB
 * PNG (tone mapped for display).
 *
 * Pixels are linear radiance in the scene's units (docs/formats.md), three
 * floats per pixel, row 0 at the top (the order both file formats store).
 *
 * Tone mapping (the PNG writer and the preview use the same curve):
 *     x  = radiance * 2^exposure          exposure in stops, per channel
 *     y  = x / (1 + x)                    Reinhard, per channel
 *     v  = srgb(y)                        the sRGB transfer function:
 *          12.92 y                 if y <= 0.0031308
 *          1.055 y^(1/2.4) - 0.055 otherwise
 *     byte = round(255 v)
 * Negative and NaN radiance display as 0. The curve is strictly increasing
 * and maps radiance 1 at exposure 0 to y = 0.5 (byte 188); +1 stop doubles
 * x before the curve. Reinhard never clips, so very bright emitters stay
 * distinguishable instead of all becoming white.
 *
 * Files are written through outfile.h: to a temporary in the same
 * directory, renamed when complete. Errors are RB_EIO with the path in err.
 */
#ifndef RB_IMAGE_H
#define RB_IMAGE_H

#include <stdint.h>
#include <stdio.h>

#include "rb.h"

#define IMAGE_MAX_DIM 32767 /* the RGBE run-length scheme's limit, and a sane bound */

typedef struct image {
    int w, h;
    float *px; /* w * h * 3 floats, row-major, row 0 at the top */
} image_t;

/* A black image; NULL if w or h is outside [1, IMAGE_MAX_DIM]. */
image_t *image_new(int w, int h);
void image_free(image_t *im);

static inline float *image_at(const image_t *im, int x, int y)
{
    return im->px + ((size_t)y * (size_t)im->w + (size_t)x) * 3;
}

/* The display curve above: radiance (linear) -> [0, 1] before the byte
 * quantisation, and the byte itself. */
double image_tonemap(double radiance, double exposure_stops);
uint8_t image_tonemap8(double radiance, double exposure_stops);

/* Radiance .hdr: "#?RADIANCE", FORMAT=32-bit_rle_rgbe, "-Y h +X w", then
 * run-length encoded scanlines (flat when w is outside [8, 32767]). */
int image_write_hdr(const image_t *im, const char *path, rb_err_t *err);

/* The same bytes into an open stream (the caller checks it for errors). */
void image_write_hdr_stream(const image_t *im, FILE *f);

/* Read a .hdr written by us or by other tools (flat or new-style RLE
 * scanlines, -Y h +X w orientation only). Returns NULL with err set. */
image_t *image_read_hdr(const char *path, rb_err_t *err);

/* 8-bit sRGB PNG through the curve above (libpng). */
int image_write_png(const image_t *im, const char *path, double exposure_stops, rb_err_t *err);

/* The same bytes into an open stream; what names it in errors. */
int image_write_png_stream(const image_t *im, FILE *f, double exposure_stops, const char *what, rb_err_t *err);

/* Read a PNG as its display values, not radiance: each channel is its
 * 8-bit sample / 255, so [0, 1] and exactly k / 255 (the tone curve is not
 * inverted). 8-bit RGB and RGBA (alpha dropped) are what it is for (a
 * screenshot); grey, palette and 16-bit files are converted to 8-bit RGB
 * by libpng. Returns NULL with err set: RB_EIO if the file cannot be
 * opened, RB_EPARSE if it is not a PNG or is corrupt, RB_ELIMIT if a side
 * exceeds IMAGE_MAX_DIM. Caller frees with image_free. */
image_t *image_read_png(const char *path, rb_err_t *err);

#endif
