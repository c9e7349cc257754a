/*
 * qpalette.h - the Quake palette (LibreQuake's gfx/palette.lmp, BSD-3;
 * see qpalette.c): entry i is qpalette_rgb[3 i .. 3 i + 2], sRGB-encoded
 * bytes. The textures of a .bsp (bspfile.c) index it.
 */
#ifndef RB_QPALETTE_H
#define RB_QPALETTE_H

#include <stdint.h>

extern const uint8_t qpalette_rgb[768];

#endif
