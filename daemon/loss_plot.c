#include "daemon/loss_plot.h"

#include "daemon/png_image.h"
#include "recon/error.h"

#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { W = 900, H = 500, LEFT = 78, RIGHT = 20, TOP = 34, BOTTOM = 44 };

/* 5x7 glyphs, one byte per row, bit 4 = leftmost column. */
static const uint8_t *glyph(char c)
{
    static const struct { char c; uint8_t rows[7]; } font[] = {
        {'0', {14, 17, 19, 21, 25, 17, 14}}, {'1', {4, 12, 4, 4, 4, 4, 14}},   {'2', {14, 17, 1, 2, 4, 8, 31}},
        {'3', {31, 2, 4, 2, 1, 17, 14}},     {'4', {2, 6, 10, 18, 31, 2, 2}},  {'5', {31, 16, 30, 1, 1, 17, 14}},
        {'6', {6, 8, 16, 30, 17, 17, 14}},   {'7', {31, 1, 2, 4, 8, 8, 8}},    {'8', {14, 17, 17, 14, 17, 17, 14}},
        {'9', {14, 17, 17, 15, 1, 2, 12}},   {'.', {0, 0, 0, 0, 0, 12, 12}},   {'-', {0, 0, 0, 31, 0, 0, 0}},
        {'+', {0, 4, 4, 31, 4, 4, 0}},       {':', {0, 12, 12, 0, 12, 12, 0}}, {'(', {2, 4, 8, 8, 8, 4, 2}},
        {')', {8, 4, 2, 2, 2, 4, 8}},        {'/', {1, 1, 2, 4, 8, 16, 16}},   {'=', {0, 0, 31, 0, 31, 0, 0}},
        {'A', {14, 17, 17, 31, 17, 17, 17}}, {'B', {30, 17, 17, 30, 17, 17, 30}}, {'C', {14, 17, 16, 16, 16, 17, 14}},
        {'D', {28, 18, 17, 17, 17, 18, 28}}, {'E', {31, 16, 16, 30, 16, 16, 31}}, {'F', {31, 16, 16, 30, 16, 16, 16}},
        {'G', {14, 17, 16, 23, 17, 17, 15}}, {'H', {17, 17, 17, 31, 17, 17, 17}}, {'I', {14, 4, 4, 4, 4, 4, 14}},
        {'J', {7, 2, 2, 2, 2, 18, 12}},      {'K', {17, 18, 20, 24, 20, 18, 17}}, {'L', {16, 16, 16, 16, 16, 16, 31}},
        {'M', {17, 27, 21, 21, 17, 17, 17}}, {'N', {17, 17, 25, 21, 19, 17, 17}}, {'O', {14, 17, 17, 17, 17, 17, 14}},
        {'P', {30, 17, 17, 30, 16, 16, 16}}, {'Q', {14, 17, 17, 17, 21, 18, 13}}, {'R', {30, 17, 17, 30, 20, 18, 17}},
        {'S', {15, 16, 16, 14, 1, 1, 30}},   {'T', {31, 4, 4, 4, 4, 4, 4}},    {'U', {17, 17, 17, 17, 17, 17, 14}},
        {'V', {17, 17, 17, 17, 17, 10, 4}},  {'W', {17, 17, 17, 21, 21, 21, 10}}, {'X', {17, 17, 10, 4, 10, 17, 17}},
        {'Y', {17, 17, 10, 4, 4, 4, 4}},     {'Z', {31, 1, 2, 4, 8, 16, 31}},   {'e', {0, 0, 14, 17, 31, 16, 14}},
    };
    for (size_t i = 0; i < sizeof font / sizeof font[0]; i++)
        if (font[i].c == c)
            return font[i].rows;
    return NULL;
}

typedef struct {
    uint8_t *px;
} canvas;

static void put(canvas *cv, int x, int y, const uint8_t rgb[3])
{
    if (x < 0 || y < 0 || x >= W || y >= H)
        return;
    memcpy(cv->px + ((size_t)y * W + x) * 3, rgb, 3);
}

static void text(canvas *cv, int x, int y, const char *s, const uint8_t rgb[3])
{
    for (; *s; s++, x += 6) {
        const uint8_t *g = glyph(*s);
        for (int r = 0; g && r < 7; r++)
            for (int c = 0; c < 5; c++)
                if (g[r] & (16 >> c))
                    put(cv, x + c, y + r, rgb);
    }
}

static void line(canvas *cv, double x0, double y0, double x1, double y1, const uint8_t rgb[3])
{
    const double dx = x1 - x0, dy = y1 - y0;
    const int n = (int)ceil(fmax(fabs(dx), fabs(dy))) + 1;
    for (int i = 0; i <= n; i++) {
        const double t = (double)i / n;
        put(cv, (int)lround(x0 + t * dx), (int)lround(y0 + t * dy), rgb);
    }
}

static void format_tick(char *buf, size_t cap, double v)
{
    if (v != 0 && (fabs(v) >= 1e5 || fabs(v) < 1e-3))
        snprintf(buf, cap, "%.1e", v);
    else
        snprintf(buf, cap, "%.4g", v);
}

/* Moving average of the finite values over `win` of them, drawn as a 2-pixel line. */
static void draw_average(canvas *cv, const long long *steps, const double *v, size_t n, size_t win, bool logy,
                         double a, double b, long long s0, long long s1, const uint8_t rgb[3])
{
    const int pw = W - LEFT - RIGHT, ph = H - TOP - BOTTOM;
    double sum = 0, px = NAN, py = NAN;
    size_t cnt = 0, first = 0;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(v[i]))
            continue;
        sum += v[i];
        cnt++;
        while (cnt > win) {
            if (isfinite(v[first])) {
                sum -= v[first];
                cnt--;
            }
            first++;
        }
        const double m = sum / (double)cnt;
        if (logy && !(m > 0))
            continue;
        const double x = LEFT + (double)(steps[i] - s0) / (double)(s1 - s0) * pw;
        const double y = TOP + ph - ((logy ? log10(m) : m) - a) / (b - a) * ph;
        if (!isnan(px)) {
            line(cv, px, py, x, y, rgb);
            line(cv, px, py + 1, x, y + 1, rgb);
        }
        px = x;
        py = y;
    }
}

int loss_plot_write(const char *path, const long long *steps, const double *loss, const double *floor, size_t n,
                    const char *title)
{
    static const uint8_t white[3] = {255, 255, 255}, black[3] = {0, 0, 0}, grey[3] = {185, 185, 185},
                         light[3] = {232, 232, 232}, blue[3] = {20, 80, 200};
    canvas cv = {malloc((size_t)W * H * 3)};
    if (!cv.px)
        return slfm_fail("%s: out of memory", path);
    for (size_t i = 0; i < (size_t)W * H; i++)
        memcpy(cv.px + 3 * i, white, 3);
    double lo = INFINITY, hi = -INFINITY;
    long long s0 = 0, s1 = 1;
    size_t good = 0;
    for (size_t i = 0; i < n; i++)
        if (isfinite(loss[i])) {
            lo = fmin(lo, loss[i]);
            hi = fmax(hi, loss[i]);
            if (!good++)
                s0 = steps[i];
            s1 = steps[i];
        }
    if (!good)
        lo = 0, hi = 1;
    if (s1 <= s0)
        s1 = s0 + 1;
    const bool logy = lo > 0 && hi / lo > 10;
    double a = logy ? log10(lo) : lo, b = logy ? log10(hi) : hi;
    if (b - a < 1e-12) {
        a -= 0.5;
        b += 0.5;
    }
    const double pad = 0.04 * (b - a);
    a -= pad;
    b += pad;
    const int pw = W - LEFT - RIGHT, ph = H - TOP - BOTTOM;
#define XP(s) (LEFT + (double)((s) - s0) / (double)(s1 - s0) * pw)
#define YP(v) (TOP + ph - ((logy ? log10(v) : (v)) - a) / (b - a) * ph)
    /* Grid and ticks. */
    char buf[32];
    for (int k = 0; k <= 5; k++) {
        const double f = k / 5.0;
        const int y = (int)lround(TOP + ph - f * ph), x = (int)lround(LEFT + f * pw);
        line(&cv, LEFT, y, LEFT + pw, y, light);
        line(&cv, x, TOP, x, TOP + ph, light);
        const double yv = a + f * (b - a);
        format_tick(buf, sizeof buf, logy ? pow(10, yv) : yv);
        text(&cv, LEFT - 6 - 6 * (int)strlen(buf), y - 3, buf, black);
        snprintf(buf, sizeof buf, "%lld", (long long)llround((double)s0 + f * (double)(s1 - s0)));
        text(&cv, x - 3 * (int)strlen(buf), TOP + ph + 8, buf, black);
    }
    line(&cv, LEFT, TOP, LEFT, TOP + ph, black);
    line(&cv, LEFT, TOP + ph, LEFT + pw, TOP + ph, black);
    text(&cv, LEFT + pw / 2 - 12, H - 16, "STEP", black);
    text(&cv, 6, TOP - 20, logy ? "LOSS (LOG)" : "LOSS", black);
    if (title)
        text(&cv, LEFT + pw / 2 - 3 * (int)strlen(title), 8, title, black);
    /* Raw losses, then the moving average. */
    double px = NAN, py = NAN;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(loss[i]) || (logy && !(loss[i] > 0)))
            continue;
        const double x = XP(steps[i]), y = YP(loss[i]);
        if (!isnan(px))
            line(&cv, px, py, x, y, grey);
        px = x;
        py = y;
    }
    const size_t win = good / 40 > 1 ? good / 40 : 1;
    draw_average(&cv, steps, loss, n, win, logy, a, b, s0, s1, blue);
    if (floor) {
        static const uint8_t red[3] = {200, 40, 30};
        draw_average(&cv, steps, floor, n, win, logy, a, b, s0, s1, red);
        text(&cv, LEFT + pw - 6 * 32, TOP + 6, "BLUE: LOSS  RED: LOSS OF THE TRUTH", black);
    }
#undef XP
#undef YP
    const int rc = png_write_file(path, cv.px, H, W, 3);
    free(cv.px);
    return rc;
}
