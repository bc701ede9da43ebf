/* Optical configuration of a (scanning) light-field microscope.
 *
 * Units: lengths in micrometres, wavelength in micrometres (vacuum), angles dimensionless.
 * Object space is the sample; the microlens array (MLA) sits at the native image plane, magnified by M.
 * The volume grid has one voxel per sensor pixel projected to object space:
 *     volume_pixel_um = mla_pitch_um / (nnum * magnification)       (0.1221 µm for 63x-1.4)
 * and the measurement grid of a scan-N light field has nnum/scan volume pixels per sample
 *     measure_pixel_um = volume_pixel_um * nnum / scan             (0.529 µm for 63x-1.4)
 */
#ifndef SLFM_RECON_OPTICS_H
#define SLFM_RECON_OPTICS_H

#include <stdbool.h>
#include <stddef.h>

typedef enum {
    SLFM_LENSLET_SQUARE = 0,
    SLFM_LENSLET_CIRCULAR = 1,
} slfm_lenslet_shape;

typedef struct {
    char preset[32];         /* name of the preset it came from, "" if custom */
    double na;               /* objective numerical aperture, 0 < na < n */
    double n;                /* immersion refractive index, >= 1 */
    double wavelength_um;    /* emission wavelength in vacuum */
    double magnification;    /* objective (+ tube lens) magnification M */
    double mla_pitch_um;     /* microlens pitch */
    double mla_focal_um;     /* microlens focal length f_ml */
    int nnum;                /* sensor pixels per lenslet per axis = angles per axis; odd */
    int scan;                /* scan positions per axis: 3 = 3x3 sLFM, 1 = unscanned LFM */
    double z_min_um;         /* first depth: source offset from the focal plane, see psf.h */
    double z_max_um;         /* last depth, inclusive when (max-min)/step is integral */
    double z_step_um;        /* > 0 */
    double view_radius;      /* views with u^2 + v^2 <= r^2 are used (u, v in -nnum/2..nnum/2) */
    int oversampling;        /* fine samples per sensor pixel in the wave-optics PSF; odd, >= 1 */
    slfm_lenslet_shape lenslet;
} slfm_optics;

/* Names of the built-in presets, NULL-terminated: "63x-1.4", "20x-0.5", "25x-1.05", "test". */
extern const char *const slfm_optics_preset_names[];

/* Fills *out with a preset. Fails naming the unknown preset and listing the known ones. */
int slfm_optics_preset(const char *name, slfm_optics *out);

/* Checks every field; the message names the first bad field and why ("na 1.6 must be below n 1.515"). */
int slfm_optics_validate(const slfm_optics *o);

/* Applies a JSON object's fields onto *o (absent fields keep their value). A "preset" field, if present,
 * first resets *o to that preset. Unknown fields and wrong types are errors naming `source`.
 * The result is validated. On error *o is unchanged. */
int slfm_optics_apply_json(slfm_optics *o, const char *json_text, size_t len, const char *source);

/* Loads a JSON file and applies it onto *o as above. */
int slfm_optics_load(const char *path, slfm_optics *o);

/* Serialises every field to a JSON object string. The caller frees. NULL on failure. */
char *slfm_optics_to_json(const slfm_optics *o);

/* Derived quantities. */
int slfm_optics_num_depths(const slfm_optics *o);           /* planes from z_min to z_max */
double slfm_optics_depth_um(const slfm_optics *o, int d);   /* z of plane d */
double slfm_optics_volume_pixel_um(const slfm_optics *o);
double slfm_optics_measure_pixel_um(const slfm_optics *o);
/* Volume-grid size for a measurement of n samples per axis: round(n * nnum / scan). */
int slfm_optics_volume_size(const slfm_optics *o, int measure_size);

/* True if the two configurations describe the same optics (preset name ignored). */
bool slfm_optics_equal(const slfm_optics *a, const slfm_optics *b);

#endif
