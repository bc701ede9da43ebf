/* Helpers for the Aravis camera tests: a fill pattern for Aravis's Fake camera that writes the slfm
 * test pattern, so the tests verify every pixel that crosses Aravis (and, for GigE, the network). */
#ifndef SLFM_TESTS_ARAVIS_TEST_UTIL_H
#define SLFM_TESTS_ARAVIS_TEST_UTIL_H

#include "drivers/frame_id.h"
#include "drivers/test_pattern.h"

#include <arv.h>
#include <pthread.h>

/* Written by the fake camera's thread, read by the test after frames arrive. */
typedef struct {
    pthread_mutex_t lock;
    uint32_t width, height;
    slfm_pixel_format format;
    slfm_frame_id_unwrapper ids; /* the test's own unwrapping of the ids the camera issues */
    uint64_t fills;
    uint64_t fill_errors;
} fake_fill;

static inline void fake_fill_init(fake_fill *f, uint32_t w, uint32_t h, slfm_pixel_format fmt)
{
    pthread_mutex_init(&f->lock, NULL);
    f->width = w;
    f->height = h;
    f->format = fmt;
    slfm_frame_id_init(&f->ids, 16, true);
    f->fills = f->fill_errors = 0;
}

/* ArvFakeCameraFillPattern: the frame's raw id and timestamp are set before the fill. */
static inline void fake_fill_pattern(ArvBuffer *buffer, void *data, guint32 exposure_us, guint32 gain,
                                     ArvPixelFormat pixel_format)
{
    (void)exposure_us;
    (void)gain;
    (void)pixel_format;
    fake_fill *f = data;
    /* At fill time the buffer's received size is still 0: the geometry comes from the test. */
    void *dst = (void *)arv_buffer_get_data(buffer, NULL);
    pthread_mutex_lock(&f->lock);
    size_t size = (size_t)f->width * f->height * slfm_pixel_format_bytes(f->format);
    uint64_t raw = arv_buffer_get_frame_id(buffer);
    slfm_test_pattern_header h = {
        .raw_id = raw,
        .id = slfm_frame_id_next(&f->ids, raw, NULL, NULL),
        .camera_timestamp_ns = arv_buffer_get_timestamp(buffer),
        .scan_index = (uint32_t)(f->fills % 9),
        .width = f->width,
        .height = f->height,
        .format = f->format,
    };
    f->fills++;
    if (slfm_test_pattern_write(&h, dst, size) < 0)
        f->fill_errors++;
    pthread_mutex_unlock(&f->lock);
}

#endif
