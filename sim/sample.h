/* Simulated fluorescent samples on a preset's volume grid, in physical units, deterministic from a seed.
 *
 * Geometry: the volume is [depth][height][width] float32; voxel (z, y, x) has its centre at
 * (z * z_step_um, y * pixel_um, x * pixel_um) micrometres (z relative to the first plane). Objects are
 * given in those coordinates and rasterised additively (overlapping fluorophores add up):
 *  - point: its whole intensity in the nearest voxel (a sub-resolution bead);
 *  - sphere (radius R) and shell (inner radius Ri, outer R): density `intensity` times the fraction of
 *    each voxel inside, estimated with 5x5x5 sub-samples in the voxels the surface crosses, so the
 *    rasterised volume matches 4/3 pi R^3 to about a percent even for beads of a voxel or two;
 *  - tube: a quadratic Bezier curve (3 control points) dilated by a radius: density times a partial-
 *    volume coverage clamp(0.5 - sdf / w, 0, 1), sdf = distance to the curve - radius, w the voxel's
 *    extent along the surface normal (a symmetric ramp: unbiased for flat surfaces; the radius is reduced
 *    to sqrt(rho^2 - w^2/12) to cancel the ramp's bias on a cylinder).
 * Rasterisation runs in parallel over planes, each plane summing the objects in list order, so the result
 * does not depend on the thread count. Random choices draw from slfm_rng_fork(seed stream, object index).
 *
 * Sample kinds (counts scale with the volume; "ref" is the seed's synthetic training volume,
 * 1989 x 1989 x 101 voxels of 0.1221 x 0.1221 x 0.2 um = 1.19e6 um^3; sizes converted to um on that grid):
 *  - beads: 3000 per ref volume (2.5e-3 / um^3), spheres of bead_radius_um (<= 0: points), intensity
 *    40 + U(0, 200);
 *  - bubbles: 150 per ref volume, radius U(1.22, 3.05) um, every third a hollow shell with
 *    0.9 <= (r / R)^2 <= 1.13, intensity 20 + U(0, 200);
 *  - tubes: 90 per ref volume, control points uniform in the volume, radius U(0.122, 0.366) um,
 *    intensity 20 + U(0, 500);
 *  - bubtub: the training mixture: tubes (80-100), bubbles (100-200), beads (1000-5000, radius
 *    U(0.122, 0.61) um) and 50 big beads (radius U(0.98, 8.8) um, intensity 40 + U(0, 200)) per ref
 *    volume, then a Gaussian blur sigma = s * (0.1, 0.1221, 0.1221) um (z, y, x), s ~ U(0.5, 3) (the
 *    seed's range; bubtub_blur_lo/hi change it: s = 0 is no blur, so a range reaching 0 also teaches
 *    structure as sharp as the unblurred beads, bubbles and tubes).
 * Counts are drawn in their ranges, scaled by volume / ref volume * density_scale and rounded
 * stochastically; each class of an explicitly requested kind has at least one object.
 *
 * Depth overhang: by default object centres (and tube control points) lie inside the depth range, so an
 * object of radius R is half as likely to cover a plane within R of the first or last plane as one in the
 * middle. depth_overhang_um > 0 extends the placement box that far beyond both ends (counts scale with the
 * box): with an overhang of at least the largest radius, structure is as dense at the ends of the range as
 * in its middle, and objects cut by the range's ends are as common as in a real sample thicker than the
 * range. Laterally the box is the volume (callers crop laterally from larger volumes).
 */
#ifndef SLFM_SIM_SAMPLE_H
#define SLFM_SIM_SAMPLE_H

#include <jansson.h>
#include <stdint.h>

typedef struct {
    int depth, height, width;
    double pixel_um;   /* lateral voxel size */
    double z_step_um;  /* axial voxel size */
} slfm_volume_geometry;

typedef enum { SLFM_OBJ_POINT, SLFM_OBJ_SPHERE, SLFM_OBJ_SHELL, SLFM_OBJ_TUBE } slfm_object_kind;

typedef struct {
    slfm_object_kind kind;
    double intensity;      /* density (sphere, shell, tube) or total (point), arbitrary units */
    double centre[3];      /* (z, y, x) um: point, sphere, shell */
    double radius;         /* um: sphere, shell (outer), tube */
    double inner_radius;   /* um: shell */
    double ctrl[3][3];     /* tube: Bezier control points (z, y, x) um */
} slfm_object;

typedef struct {
    slfm_object *items;
    int count, cap;
} slfm_object_list;

int slfm_object_list_push(slfm_object_list *l, const slfm_object *o);
void slfm_object_list_free(slfm_object_list *l);

/* Adds the objects into volume (which the caller zeroes or fills). */
int slfm_rasterize(const slfm_object_list *l, const slfm_volume_geometry *g, float *volume);

/* Separable Gaussian blur in place; sigma in voxels per axis (z, y, x; 0 skips an axis), kernel
 * truncated at 4 sigma and normalised, mirror boundaries (d c b a | a b c d). */
int slfm_gaussian_blur3d(float *volume, int depth, int height, int width, const double sigma_vox[3]);

typedef enum { SLFM_SAMPLE_BEADS, SLFM_SAMPLE_BUBBLES, SLFM_SAMPLE_TUBES, SLFM_SAMPLE_BUBTUB } slfm_sample_kind;

typedef struct {
    slfm_sample_kind kind;
    uint64_t seed;
    double density_scale;    /* multiplies every count; 0: 1 */
    double bead_radius_um;   /* beads only: < 0 -> 0.25 um (500 nm beads); 0 -> points */
    /* Extra blur sigma in um (z, y, x) applied after rasterising (bubtub adds its own random blur). */
    double blur_sigma_um[3];
    double depth_overhang_um;  /* placement box beyond each end of the depth range, um (0: none; <= 1000) */
    /* bubtub only: its blur factor s ~ U(lo, hi), 0 <= lo <= hi <= 10 (default 0.5, 3). */
    double bubtub_blur_lo, bubtub_blur_hi;
} slfm_sample_options;

void slfm_sample_options_default(slfm_sample_options *o);

/* Parses "beads", "bubbles", "tubes", "bubtub". */
int slfm_sample_kind_parse(const char *name, slfm_sample_kind *out);
const char *slfm_sample_kind_name(slfm_sample_kind k);

/* Fills volume ([depth][height][width], overwritten) with a sample. *meta (may be NULL) receives a JSON
 * object describing it (kind, seed, counts, radii ranges, blur); the caller decrefs. */
int slfm_sample_generate(const slfm_sample_options *opt, const slfm_volume_geometry *g, float *volume,
                         json_t **meta);

#endif
