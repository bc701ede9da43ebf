/* The wave-optics light-field PSF: sampling validation; an in-focus point at the on-axis lenslet centre
 * lands behind that lenslet as the pupil image; flux normalisation and re-indexing checked against the
 * single-source light-field images; the centroid table's two definitions; the D4 mirror symmetries of views (without the symmetry shortcut),
 * the shortcut against the full computation, the +-z relation; centroids against the geometric ray
 * directions (63x-1.4); convergence in margin and oversampling; aberrated pupils (a tilt moves every
 * view by -2 c lambda / NA, astigmatism keeps the mirrors but breaks the transpose); options and
 * progress/cancellation. Small optics keep it fast. */
#include "recon/error.h"
#include "recon/psf.h"
#include "recon/psf_model.h"
#include "tests/check.h"
#include "tests/psf_test_optics.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Tests plan with FFTW_ESTIMATE: planning time would dominate these small transforms. */
static slfm_psf_tuning quick_tuning(void)
{
    slfm_psf_tuning t;
    slfm_psf_tuning_default(&t);
    t.measure_plans = false;
    return t;
}

static slfm_psf *generate(const slfm_optics *o, const slfm_psf_options *opt, const slfm_psf_tuning *t)
{
    slfm_psf *psf = NULL;
    slfm_psf_tuning q = quick_tuning();
    if (!t)
        t = &q;
    if (slfm_psf_generate_tuned(o, opt, t, NULL, &psf, NULL) != 0) {
        fprintf(stderr, "generate: %s\n", slfm_error());
        check_failures++;
        return NULL;
    }
    return psf;
}

static int view_of(const slfm_psf *psf, int u, int v)
{
    for (int a = 0; a < psf->nviews; a++)
        if (psf->views[a].u == u && psf->views[a].v == v)
            return a;
    return -1;
}

/* Kernel value at offset (dy, dx) from the centre, 0 outside the support. */
static double at(const slfm_psf *psf, int a, int d, int dy, int dx)
{
    const int r = psf->radius[d], s = 2 * r + 1;
    if (abs(dy) > r || abs(dx) > r)
        return 0;
    return slfm_psf_kernel(psf, a, d)[(size_t)(dy + r) * s + dx + r];
}

static double kernel_max(const slfm_psf *psf, int d)
{
    double m = 0;
    for (int a = 0; a < psf->nviews; a++) {
        const int s = slfm_psf_side(psf, d);
        const float *k = slfm_psf_kernel(psf, a, d);
        for (int i = 0; i < s * s; i++)
            if (k[i] > m)
                m = k[i];
    }
    return m;
}

static void test_sampling_validation(void)
{
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    o.oversampling = 1;
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    slfm_psf *psf = NULL;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) != 0 && psf == NULL);
    CHECK_MSG(strstr(slfm_error(), "oversampling") != NULL, "%s", slfm_error());
    /* An invalid optics field is named. */
    slfm_optics_preset("63x-1.4", &o);
    o.na = 1.6;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) != 0);
    CHECK_MSG(strstr(slfm_error(), "na 1.6") != NULL, "%s", slfm_error());
}

/* An in-focus point at the centre of the on-axis lenslet of 63x-1.4: nearly all light behind that lenslet,
 * spread over its pixels as the image of the pupil (radius NA f / (M pixel) = 6.07 pixels, brighter
 * towards the rim where the aplanatic emission pupil carries 1/cos(theta) per unit area). */
static void test_on_axis_focus(void)
{
    const slfm_psf_tuning quick = quick_tuning();
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    float *img;
    int side, k;
    double lost;
    CHECK_MSG(slfm_psf_source_image(&o, &opt, &quick, 0, 0, 0, &img, &side, &k, &lost) == 0, "%s", slfm_error());
    if (!img)
        return;
    const int n = o.nnum, c = n / 2;
    double total = 0, lenslet = 0, disc = 0, centre = 0, rim = 0;
    int ncentre = 0, nrim = 0;
    for (int y = 0; y < side; y++)
        for (int x = 0; x < side; x++)
            total += img[(size_t)y * side + x];
    for (int u = -c; u <= c; u++)
        for (int v = -c; v <= c; v++) {
            double val = img[(size_t)(k * n + u + c) * side + (k * n + v + c)];
            lenslet += val;
            double r = hypot(u, v);
            if (r <= 6.5)
                disc += val;
            if (r <= 1.5) {
                centre += val;
                ncentre++;
            }
            if (r >= 3 && r <= 4.5) {
                rim += val;
                nrim++;
            }
        }
    CHECK_MSG(total > 0.97 && total <= 1 + 1e-6, "image sum %g", total); /* all but the far diffraction tails */
    CHECK_MSG(lost < 1e-3, "lost %g", lost);
    CHECK_MSG(lenslet > 0.9, "only %.3f of the light behind the on-axis lenslet", lenslet);
    CHECK_MSG(disc > 0.97 * lenslet, "%.3f of the lenslet's light inside the pupil image", disc / lenslet);
    /* Geometric share of the central 3x3 pixels: their area over the pupil image's, weighted by 1/cos. */
    const double sa = o.na / o.n, rp = o.na / o.magnification * o.mla_focal_um / (o.mla_pitch_um / n);
    const double mean_sec = 2 / (sa * sa) * (1 - sqrt(1 - sa * sa));
    const double expect = 9 / (M_PI * rp * rp) / mean_sec;
    double centre9 = 0;
    for (int u = -1; u <= 1; u++)
        for (int v = -1; v <= 1; v++)
            centre9 += img[(size_t)(k * n + u + c) * side + (k * n + v + c)];
    CHECK_MSG(fabs(centre9 / lenslet / expect - 1) < 0.3, "central 3x3 holds %.4f of the lenslet's light, pupil image %.4f",
              centre9 / lenslet, expect);
    const double brighten = (rim / nrim) / (centre / ncentre);
    CHECK_MSG(brighten > 1.1 && brighten < 1.6, "rim / centre per pixel %.3f (1/cos at sin 0.6: 1.26)", brighten);
    printf("in focus, on-axis: %.4f behind the lenslet, %.4f of it in the pupil image, rim/centre %.3f, lost %.1e\n",
           lenslet, disc / lenslet, brighten, lost);
    free(img);
}

/* Flux and re-indexing against independent single-source images (no symmetry, no re-indexing there). */
static void test_flux_and_reindexing(void)
{
    const slfm_psf_tuning quick = quick_tuning();
    slfm_optics o = small_optics();
    o.z_min_um = o.z_max_um = 1.0;
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.view_radius = o.nnum; /* every view */
    opt.threshold = -1;       /* none */
    slfm_psf *psf = generate(&o, &opt, NULL);
    if (!psf)
        return;
    const int n = o.nnum, c = n / 2;
    CHECK_INT(psf->nviews, n * n);
    double sum = 0;
    for (size_t i = 0; i < psf->data_len; i++)
        sum += psf->data[i];
    double *view_flux = calloc((size_t)n * n, sizeof *view_flux);
    double worst = 0, peak = kernel_max(psf, 0), images = 0;
    for (int a = -c; a <= c; a++)
        for (int b = -c; b <= c; b++) {
            float *img;
            int side, k;
            if (slfm_psf_source_image(&o, &opt, &quick, 1.0, a, b, &img, &side, &k, NULL) != 0) {
                CHECK_MSG(0, "%s", slfm_error());
                continue;
            }
            double isum = 0;
            for (int i = 0; i < side * side; i++)
                isum += img[i];
            /* Normalised to the source's whole light: the grid holds all but the far diffraction tails. */
            CHECK_MSG(isum > 0.97 && isum <= 1 + 1e-6, "source (%d, %d): image sum %g", a, b, isum);
            images += isum;
            for (int li = -k; li <= k; li++)
                for (int lj = -k; lj <= k; lj++)
                    for (int u = -c; u <= c; u++)
                        for (int v = -c; v <= c; v++) {
                            double val = img[(size_t)((li + k) * n + u + c) * side + (lj + k) * n + v + c];
                            view_flux[(u + c) * n + v + c] += val;
                            int va = view_of(psf, u, v);
                            double e = fabs(at(psf, va, 0, n * li - a, n * lj - b) - val);
                            if (e > worst)
                                worst = e;
                        }
            free(img);
        }
    CHECK_MSG(worst < 1e-5 * peak, "kernel vs source images: %g of the peak", worst / peak);
    /* All views, no threshold: the kernels hold exactly the sources' light, sum_a sum H = sum of the
     * nnum^2 source images <= nnum^2. */
    CHECK_MSG(fabs(sum - images) < 1e-5 * images, "flux %.6f vs the source images' %.6f", sum, images);
    CHECK(sum <= n * n && sum > 0.97 * n * n);
    for (int va = 0; va < psf->nviews; va++) {
        double f = 0;
        const int s = slfm_psf_side(psf, 0);
        const float *kk = slfm_psf_kernel(psf, va, 0);
        for (int i = 0; i < s * s; i++)
            f += kk[i];
        CHECK_CLOSE(f, view_flux[(psf->views[va].u + c) * n + psf->views[va].v + c], 1e-5);
    }
    free(view_flux);
    slfm_psf_free(psf);

    /* The default threshold: what is kept is >= 0.5 % of the depth's largest light-field value. */
    o = small_optics();
    slfm_psf_options_default(&opt);
    psf = generate(&o, &opt, NULL);
    if (!psf)
        return;
    for (int d = 0; d < psf->ndepths; d += psf->ndepths - 1) {
        /* The largest value over every source: by the mirror symmetry 0 <= a <= b <= c suffice. */
        double smax = 0;
        for (int a = 0; a <= c; a++)
            for (int b = a; b <= c; b++) {
                float *img;
                int side, k;
                if (slfm_psf_source_image(&o, &opt, &quick, psf->z_um[d], a, b, &img, &side, &k, NULL) != 0)
                    continue;
                for (int i = 0; i < side * side; i++)
                    if (img[i] > smax)
                        smax = img[i];
                free(img);
            }
        double flux = 0, smallest = 1e30;
        for (int a = 0; a < psf->nviews; a++) {
            const int s = slfm_psf_side(psf, d);
            const float *kk = slfm_psf_kernel(psf, a, d);
            for (int i = 0; i < s * s; i++) {
                flux += kk[i];
                if (kk[i] > 0 && kk[i] < smallest)
                    smallest = kk[i];
            }
        }
        CHECK_MSG(smallest >= 0.005 * smax * (1 - 1e-5), "depth %d: kept %g below 0.5 %% of %g", d, smallest, smax);
        CHECK_MSG(flux <= n * n && flux > 0.3 * psf->nviews, "depth %d: flux %g", d, flux);
    }
    slfm_psf_free(psf);
}

/* The centroid table is the centre of mass of the un-thresholded light: the same whatever the threshold,
 * equal to the kernels' own centres of mass when nothing is thresholded (the kernels then hold all the
 * light on the grid; computed independently, from the kernels), and not to those of thresholded kernels.
 * slfm_psf_update_centroids switches to the kernels' definition. */
static void test_centroid_definitions(void)
{
    slfm_optics o = small_optics();
    slfm_psf_options none, dflt;
    slfm_psf_options_default(&none);
    slfm_psf_options_default(&dflt);
    none.threshold = -1;
    slfm_psf *p0 = generate(&o, &none, NULL), *p1 = generate(&o, &dflt, NULL);
    if (p0 && p1) {
        const size_t n = (size_t)p0->nviews * p0->ndepths * 2;
        CHECK(!p0->centroid_of_kernels && !p1->centroid_of_kernels);
        CHECK_MSG(memcmp(p0->centroid, p1->centroid, sizeof(float) * n) == 0, "the threshold changed the table");
        float *light = malloc(sizeof *light * n);
        memcpy(light, p0->centroid, sizeof *light * n);
        slfm_psf_update_centroids(p0);
        slfm_psf_update_centroids(p1);
        CHECK(p0->centroid_of_kernels);
        double same = 0, bias = 0;
        for (size_t i = 0; i < n; i++) {
            same = fmax(same, fabs(p0->centroid[i] - light[i]));
            bias = fmax(bias, fabs(p1->centroid[i] - light[i]));
        }
        printf("centroids: light vs un-thresholded kernels %.1e px; vs thresholded kernels %.3f px\n", same, bias);
        CHECK_MSG(same < 1e-4, "light's centroid vs the un-thresholded kernels': %g px", same);
        CHECK_MSG(bias > 1e-3, "the threshold should move the kernels' centres of mass (%g px)", bias);
        free(light);
    }
    slfm_psf_free(p0);
    slfm_psf_free(p1);
}

static double mirror_error(const slfm_psf *psf, int mode)
{
    /* mode 0: H(-u,v)(dy,dx) = H(u,v)(-dy,dx); 1: H(u,-v)(dy,dx) = H(u,v)(dy,-dx); 2: H(v,u)(dy,dx) = H(u,v)(dx,dy) */
    double worst = 0;
    for (int d = 0; d < psf->ndepths; d++) {
        const int r = psf->radius[d];
        for (int a = 0; a < psf->nviews; a++) {
            const int u = psf->views[a].u, v = psf->views[a].v;
            const int b = mode == 0 ? view_of(psf, -u, v) : mode == 1 ? view_of(psf, u, -v) : view_of(psf, v, u);
            if (b < 0)
                continue;
            for (int dy = -r; dy <= r; dy++)
                for (int dx = -r; dx <= r; dx++) {
                    double p = at(psf, a, d, dy, dx);
                    double q = mode == 0 ? at(psf, b, d, -dy, dx) : mode == 1 ? at(psf, b, d, dy, -dx) : at(psf, b, d, dx, dy);
                    if (fabs(p - q) > worst)
                        worst = fabs(p - q);
                }
        }
    }
    return worst;
}

static void test_symmetries(void)
{
    slfm_optics o = small_optics();
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.threshold = -1; /* exact comparisons: no threshold to flip values that differ by rounding */
    slfm_psf_tuning full = quick_tuning();
    full.symmetry = false;
    slfm_psf *sym = generate(&o, &opt, NULL), *all = generate(&o, &opt, &full);
    if (!sym || !all) {
        slfm_psf_free(sym);
        slfm_psf_free(all);
        return;
    }
    const double peak = kernel_max(all, all->ndepths / 2);
    /* Without the shortcut nothing enforces the mirrors: they hold by the physics and the centred grid. */
    for (int mode = 0; mode < 3; mode++) {
        double e = mirror_error(all, mode);
        CHECK_MSG(e < 1e-5 * peak, "mirror %d violated by %g of the peak", mode, e / peak);
    }
    /* The shortcut (28 of 169 sources, conjugate fields for -z) gives the same kernels. */
    double worst = 0;
    for (int d = 0; d < sym->ndepths; d++) {
        CHECK_INT(sym->radius[d], all->radius[d]);
        for (size_t i = 0; i < sym->data_len && i < all->data_len; i++)
            if (fabs(sym->data[i] - all->data[i]) > worst)
                worst = fabs(sym->data[i] - all->data[i]);
    }
    CHECK_MSG(worst < 1e-5 * peak, "symmetry shortcut differs by %g of the peak", worst / peak);
    /* +-z: the objective's field is exactly conjugate, but the MLA is not, so the angular PSF of a view at
     * -z is its point mirror at +z only approximately (documented): measure it. */
    double num = 0, den = 0, cen = 0;
    const int nd = all->ndepths;
    for (int d = 0; d < nd / 2; d++) {
        const int e = nd - 1 - d, r = all->radius[d] > all->radius[e] ? all->radius[d] : all->radius[e];
        CHECK_CLOSE(all->z_um[d], -all->z_um[e], 1e-9);
        for (int a = 0; a < all->nviews; a++) {
            for (int dy = -r; dy <= r; dy++)
                for (int dx = -r; dx <= r; dx++) {
                    double p = at(all, a, d, dy, dx), q = at(all, a, e, -dy, -dx);
                    num += fabs(p - q);
                    den += p + q;
                }
            const float *cd = all->centroid + ((size_t)a * nd + d) * 2, *ce = all->centroid + ((size_t)a * nd + e) * 2;
            double s = fabs(cd[0] + ce[0]) + fabs(cd[1] + ce[1]);
            if (s > cen)
                cen = s;
        }
    }
    printf("+-z point mirror: relative L1 difference %.3f, centroid asymmetry up to %.3f px\n", num / den, cen);
    CHECK_MSG(num / den < 0.25, "+-z mirror L1 difference %.3f", num / den);
    CHECK_MSG(cen < 0.7, "+-z centroid asymmetry %.3f px", cen);
    slfm_psf_free(sym);
    slfm_psf_free(all);
}

/* Least-squares line c = c0 + s z. */
static void fit_line(const double *z, const double *c, int n, double *slope, double *offset, double *resid)
{
    double sz = 0, sc = 0, szz = 0, szc = 0;
    for (int i = 0; i < n; i++) {
        sz += z[i];
        sc += c[i];
        szz += z[i] * z[i];
        szc += z[i] * c[i];
    }
    *slope = (n * szc - sz * sc) / (n * szz - sz * sz);
    *offset = (sc - *slope * sz) / n;
    *resid = 0;
    for (int i = 0; i < n; i++) {
        double e = fabs(c[i] - (*offset + *slope * z[i]));
        if (e > *resid)
            *resid = e;
    }
}

/* The geometric ray of the discrete view pixel (u, v): sensor positions y, x in [u - 1/2, u + 1/2] x
 * [v - 1/2, v + 1/2] pixels behind a lenslet see object-side directions with n sin(theta) (per axis)
 * rho = M (y, x) pixel / f_ml (Abbe sine condition); a ray of direction rho moves by z rho / sqrt(n^2 -
 * |rho|^2) laterally; the aplanatic emission pupil carries 1/cos(theta) per unit rho-area. *py, *px: the
 * centre ray's shift (the n sin(theta_u) = M |u| (pitch / nnum) / f_ml) and *ay, *ax the pixel's
 * light-weighted mean, in volume pixels per micrometre. */
static void pixel_rays(const slfm_optics *o, int u, int v, double *py, double *px, double *ay, double *ax)
{
    const double vox = slfm_optics_volume_pixel_um(o), step = o->magnification * o->mla_pitch_um / o->nnum / o->mla_focal_um;
    const double n = o->n;
    double ry = u * step, rx = v * step, t = sqrt(n * n - ry * ry - rx * rx);
    *py = ry / t / vox;
    *px = rx / t / vox;
    double w = 0, sy = 0, sx = 0;
    const int q = 64;
    for (int i = 0; i < q; i++)
        for (int j = 0; j < q; j++) {
            ry = (u - 0.5 + (i + 0.5) / q) * step;
            rx = (v - 0.5 + (j + 0.5) / q) * step;
            t = sqrt(n * n - ry * ry - rx * rx);
            const double wt = n / t;
            w += wt;
            sy += wt * ry / t;
            sx += wt * rx / t;
        }
    *ay = sy / w / vox;
    *ax = sx / w / vox;
}

typedef struct {
    double axis;   /* axis views (u, 0), (0, v): |slope / centre ray - 1| per axis */
    double centre; /* all views: |slope - centre ray| / |centre ray| */
    double pixel;  /* all views: |slope - pixel's mean ray| / |pixel's mean ray| */
    double lin;    /* largest departure from the fitted line / the largest shift */
    double offset; /* largest |in-focus offset| of the fitted lines, volume pixels */
} ray_errors;

/* Fits each view's centroid (dy, dx) against z and compares the slopes with the rays (the centre view
 * has none). print: one line per view. */
static ray_errors ray_fit(const slfm_optics *o, const slfm_psf *psf, bool print)
{
    ray_errors e = {0};
    for (int a = 0; a < psf->nviews; a++) {
        const int u = psf->views[a].u, v = psf->views[a].v;
        if (u == 0 && v == 0)
            continue;
        double ray[2], avg[2], slope[2];
        pixel_rays(o, u, v, &ray[0], &ray[1], &avg[0], &avg[1]);
        for (int axis = 0; axis < 2; axis++) {
            double c[16], offset, resid;
            for (int d = 0; d < psf->ndepths; d++)
                c[d] = psf->centroid[((size_t)a * psf->ndepths + d) * 2 + axis];
            fit_line(psf->z_um, c, psf->ndepths, &slope[axis], &offset, &resid);
            const double lin = resid / (hypot(ray[0], ray[1]) * o->z_max_um);
            if (lin > e.lin)
                e.lin = lin;
            if (fabs(offset) > e.offset)
                e.offset = fabs(offset);
            if ((axis == 0 ? u : v) != 0 && (axis == 0 ? v : u) == 0 && fabs(slope[axis] / ray[axis] - 1) > e.axis)
                e.axis = fabs(slope[axis] / ray[axis] - 1);
        }
        const double vc = hypot(slope[0] - ray[0], slope[1] - ray[1]) / hypot(ray[0], ray[1]);
        const double vp = hypot(slope[0] - avg[0], slope[1] - avg[1]) / hypot(avg[0], avg[1]);
        if (print && u >= 0 && v >= 0 && v <= u)
            printf("  view (%d, %d): slope (%.4f, %.4f) px/um; centre ray (%.4f, %.4f) %+.2f %%; pixel's mean ray "
                   "(%.4f, %.4f) %+.2f %%\n",
                   u, v, slope[0], slope[1], ray[0], ray[1], 100 * vc * (hypot(slope[0], slope[1]) > hypot(ray[0], ray[1]) ? 1 : -1),
                   avg[0], avg[1], 100 * vp * (hypot(slope[0], slope[1]) > hypot(avg[0], avg[1]) ? 1 : -1));
        if (vc > e.centre)
            e.centre = vc;
        if (vp > e.pixel)
            e.pixel = vp;
    }
    return e;
}

/* Centroids of 63x-1.4 views move linearly with z along the geometric rays (shift z tan(theta), volume
 * pixels), with the default threshold: the centroid table is the un-thresholded light's centre of mass,
 * so the threshold does not change it (checked exactly on small optics in test_flux_and_reindexing).
 * - Axis views against the ray n sin(theta_u) = M |u| (pitch / nnum) / f_ml: within 2 %.
 * - Every view against its pixel's mean ray (the geometric prediction for a pixel of finite size: the
 *   centre ray is its small-pixel limit, 0.6-1.4 % lower because tan(theta) is convex): within 2 %.
 *   Against the centre ray diagonal views miss by up to 2.9 %, recorded in docs/psf.md.
 * - What remains is the lenslets' diffraction (lambda f_ml nnum / pitch^2 = 1.4 sensor pixels): it
 *   halves at half the wavelength. */
static void test_centroids_follow_rays(void)
{
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    o.z_min_um = -8;
    o.z_max_um = 8;
    o.z_step_um = 8;
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    slfm_psf *psf = generate(&o, &opt, NULL);
    if (!psf)
        return;
    printf("63x-1.4, z -8, 0, 8 um, default threshold:\n");
    const ray_errors e = ray_fit(&o, psf, true);
    printf("centroid slope vs the centre ray: axis views %.2f %%, all views %.2f %%; vs the pixel's mean ray "
           "%.2f %%; non-linearity %.3f %%; in-focus offsets up to %.3f px\n",
           100 * e.axis, 100 * e.centre, 100 * e.pixel, 100 * e.lin, e.offset);
    CHECK_MSG(e.axis < 0.02, "axis views off the centre ray by %.2f %%", 100 * e.axis);
    CHECK_MSG(e.pixel < 0.02, "views off their pixel's ray by %.2f %%", 100 * e.pixel);
    CHECK_MSG(e.centre < 0.03, "views off the centre ray by %.2f %%", 100 * e.centre);
    CHECK_MSG(e.lin < 0.001, "centroids depart from a line by %.3f %% of the largest shift", 100 * e.lin);
    /* +-z: each view's kernel at -8 um against its point mirror at +8 um (recorded in docs/psf.md). */
    const int nd = psf->ndepths, rr = psf->radius[0] > psf->radius[nd - 1] ? psf->radius[0] : psf->radius[nd - 1];
    double num = 0, den = 0;
    for (int b = 0; b < psf->nviews; b++)
        for (int dy = -rr; dy <= rr; dy++)
            for (int dx = -rr; dx <= rr; dx++) {
                double p = at(psf, b, 0, dy, dx), q = at(psf, b, nd - 1, -dy, -dx);
                num += fabs(p - q);
                den += p + q;
            }
    printf("63x-1.4 kernels at -8 um vs point-mirrored +8 um: relative L1 difference %.3f\n", num / den);
    CHECK_MSG(num / den < 0.1, "+-8 um point mirror off by %.3f", num / den);
    /* Sign: positive z (farther from the objective) moves view u > 0 towards +y. */
    int a = view_of(psf, 3, 0);
    CHECK(a >= 0 && psf->centroid[((size_t)a * psf->ndepths + psf->ndepths - 1) * 2] > 10);
    slfm_psf_free(psf);

    /* The departure from the pixel's ray is diffraction: at half the wavelength (oversampling 7 keeps the
     * sampling) it halves; z -4, 0, 4 um keeps the finer grid small. */
    o.z_min_um = -4;
    o.z_max_um = 4;
    o.z_step_um = 4;
    ray_errors e1 = {0}, e2 = {0};
    psf = generate(&o, &opt, NULL);
    if (psf)
        e1 = ray_fit(&o, psf, false);
    slfm_psf_free(psf);
    o.preset[0] = '\0';
    o.wavelength_um /= 2;
    o.oversampling = 7;
    psf = generate(&o, &opt, NULL);
    if (psf)
        e2 = ray_fit(&o, psf, false);
    slfm_psf_free(psf);
    printf("z -4, 0, 4 um: off the pixel's mean ray by %.2f %% at 525 nm, %.2f %% at 262.5 nm (ratio %.2f)\n",
           100 * e1.pixel, 100 * e2.pixel, e2.pixel / e1.pixel);
    CHECK_MSG(e1.pixel > 0.005 && e2.pixel > 0.3 * e1.pixel && e2.pixel < 0.7 * e1.pixel,
              "the departure from the pixel's ray does not scale with the wavelength: %.2f %% -> %.2f %%",
              100 * e1.pixel, 100 * e2.pixel);
}

static void test_convergence(void)
{
    slfm_optics o = small_optics();
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    slfm_psf_tuning wide = quick_tuning();
    wide.margin_pitches = 6;
    slfm_psf *base = generate(&o, &opt, NULL), *far = generate(&o, &opt, &wide);
    slfm_optics o5 = o;
    o5.oversampling = 5;
    slfm_psf *fine = generate(&o5, &opt, NULL);
    if (base && far && fine) {
        double wm = 0, wc = 0, fc = 0;
        for (int d = 0; d < base->ndepths; d++) {
            const double peak = kernel_max(base, d);
            for (int a = 0; a < base->nviews; a++) {
                const int r = base->radius[d];
                for (int dy = -r; dy <= r; dy++)
                    for (int dx = -r; dx <= r; dx++) {
                        double e = fabs(at(base, a, d, dy, dx) - at(far, a, d, dy, dx)) / peak;
                        if (e > wm)
                            wm = e;
                    }
                for (int i = 0; i < 2; i++) {
                    size_t k = ((size_t)a * base->ndepths + d) * 2 + i;
                    if (fabs(base->centroid[k] - far->centroid[k]) > wc)
                        wc = fabs(base->centroid[k] - far->centroid[k]);
                    if (fabs(base->centroid[k] - fine->centroid[k]) > fc)
                        fc = fabs(base->centroid[k] - fine->centroid[k]);
                }
            }
        }
        printf("margin 3 -> 6 pitches: kernels %.1e of the peak, centroids %.4f px; oversampling 3 -> 5: centroids %.4f px\n",
               wm, wc, fc);
        CHECK_MSG(wm < 1e-3, "margin changes kernels by %g of the peak", wm);
        /* The centroids are the light's over the whole grid, so its far tails count (0.2 % of the shift at most). */
        CHECK_MSG(wc < 0.02, "margin changes centroids by %g px", wc);
        CHECK_MSG(fc < 0.05, "oversampling changes centroids by %g px", fc);
    }
    slfm_psf_free(base);
    slfm_psf_free(far);
    slfm_psf_free(fine);
}

static void test_aberrations(void)
{
    slfm_optics o = small_optics();
    slfm_psf_options opt, tilt, astig, tiny;
    slfm_psf_options_default(&opt);
    opt.threshold = -1; /* a threshold would turn rounding-level differences into threshold-sized ones */
    tilt = astig = tiny = opt;
    const double c2 = 0.1;
    tilt.zernike_waves[2] = c2;   /* x tilt */
    astig.zernike_waves[6] = 0.15; /* astigmatism, cos 2 phi */
    tiny.zernike_waves[6] = 1e-7;
    slfm_psf *p0 = generate(&o, &opt, NULL), *pt = generate(&o, &tilt, NULL), *pa = generate(&o, &astig, NULL),
             *py = generate(&o, &tiny, NULL);
    if (p0 && pt && pa && py) {
        /* The 2-D pupil path (no symmetry shortcut) against the radial one. */
        double worst = 0;
        for (int d = 0; d < p0->ndepths; d++) {
            const double peak = kernel_max(p0, d);
            for (int a = 0; a < p0->nviews; a++) {
                const int r = p0->radius[d];
                for (int dy = -r; dy <= r; dy++)
                    for (int dx = -r; dx <= r; dx++) {
                        double e = fabs(at(p0, a, d, dy, dx) - at(py, a, d, dy, dx)) / peak;
                        if (e > worst)
                            worst = e;
                    }
            }
        }
        CHECK_MSG(worst < 1e-4, "aberrated path with a negligible aberration differs by %g of the peak", worst);
        /* Tilt: U(x) -> U(x + 2 c lambda / NA): every view moves by -2 c lambda / NA along x. */
        const double shift = -2 * c2 * o.wavelength_um / o.na / slfm_optics_volume_pixel_um(&o);
        double wt = 0;
        for (size_t k = 0; k < (size_t)p0->nviews * p0->ndepths; k++) {
            double ex = fabs(pt->centroid[2 * k + 1] - p0->centroid[2 * k + 1] - shift);
            double ey = fabs(pt->centroid[2 * k] - p0->centroid[2 * k]);
            if (ex > wt)
                wt = ex;
            if (ey > wt)
                wt = ey;
        }
        CHECK_MSG(wt < 0.03 * fabs(shift), "tilt moves centroids off the expected %.3f px by up to %.3f", shift, wt);
        /* Astigmatism cos 2 phi is even in x and in y, so both mirrors hold, but not the transpose. */
        const double peak = kernel_max(pa, pa->ndepths / 2);
        CHECK_MSG(mirror_error(pa, 0) < 1e-5 * peak, "astigmatism: y mirror %g", mirror_error(pa, 0) / peak);
        CHECK_MSG(mirror_error(pa, 1) < 1e-5 * peak, "astigmatism: x mirror %g", mirror_error(pa, 1) / peak);
        CHECK_MSG(mirror_error(pa, 2) > 1e-2 * peak, "astigmatism kept the transpose symmetry (%g)",
                  mirror_error(pa, 2) / peak);
        CHECK_INT(memcmp(pa->zernike_waves, astig.zernike_waves, sizeof pa->zernike_waves), 0);
        /* The symmetries the aberration keeps are still used: astigmatism cos 2 phi keeps both mirrors
         * (16 of 49 source positions), a tilt or coma along x keeps the y mirror (28 of 49), and the
         * result equals the computation without any shortcut. */
        slfm_psf_tuning none = quick_tuning();
        none.symmetry = false;
        slfm_psf_tuning q = quick_tuning();
        slfm_psf_stats st_sym, st_none, st_tilt;
        slfm_psf *pa_none = NULL, *pt2 = NULL, *pa2 = NULL;
        CHECK(slfm_psf_generate_tuned(&o, &astig, &q, NULL, &pa2, &st_sym) == 0);
        CHECK(slfm_psf_generate_tuned(&o, &astig, &none, NULL, &pa_none, &st_none) == 0);
        CHECK(slfm_psf_generate_tuned(&o, &tilt, &q, NULL, &pt2, &st_tilt) == 0);
        CHECK_INT(st_sym.sources_per_depth, 16);
        CHECK_INT(st_none.sources_per_depth, 49);
        CHECK_INT(st_tilt.sources_per_depth, 28);
        if (pa2 && pa_none) {
            double e = 0;
            for (size_t i = 0; i < pa2->data_len && i < pa_none->data_len; i++)
                if (fabs(pa2->data[i] - pa_none->data[i]) > e)
                    e = fabs(pa2->data[i] - pa_none->data[i]);
            CHECK_MSG(e < 1e-5 * peak, "astigmatism with its symmetries vs none: %g of the peak", e / peak);
        }
        slfm_psf_free(pa2);
        slfm_psf_free(pa_none);
        slfm_psf_free(pt2);
    }
    slfm_psf_free(p0);
    slfm_psf_free(pt);
    slfm_psf_free(pa);
    slfm_psf_free(py);
}

typedef struct {
    int calls, cancel_after, bad;
    double last;
    char stages[256];
} progress_log;

static int on_progress(void *ctx, double done, double total, const char *stage)
{
    progress_log *p = ctx;
    p->calls++;
    if (done > total * (1 + 1e-12) || done + 1e-9 < p->last)
        p->bad++;
    p->last = done;
    if (!strstr(p->stages, stage) && strlen(p->stages) + strlen(stage) + 2 < sizeof p->stages) {
        strcat(p->stages, stage);
        strcat(p->stages, ";");
    }
    return p->cancel_after > 0 && p->calls >= p->cancel_after;
}

static void test_progress_and_options(void)
{
    slfm_optics o = small_optics();
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    progress_log log = {0};
    slfm_progress hook = {on_progress, &log};
    slfm_psf *psf = NULL;
    const slfm_psf_tuning quick = quick_tuning();
    CHECK(slfm_psf_generate_tuned(&o, &opt, &quick, &hook, &psf, NULL) == 0);
    CHECK(log.calls > 3 && log.bad == 0);
    CHECK_MSG(strstr(log.stages, "objective field") && strstr(log.stages, "light field"), "stages %s", log.stages);
    CHECK_INT(psf ? psf->nviews : 0, 13); /* view radius 2 */
    slfm_psf_free(psf);
    progress_log stop = {.cancel_after = 3};
    hook.ctx = &stop;
    psf = NULL;
    CHECK(slfm_psf_generate(&o, &opt, &hook, &psf) != 0 && psf == NULL);
    CHECK_MSG(strstr(slfm_error(), "cancelled") != NULL, "%s", slfm_error());

    /* View selection. */
    opt.view_radius = 0;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) == 0);
    CHECK(psf && psf->nviews == 1 && psf->views[0].u == 0 && psf->views[0].v == 0);
    slfm_psf_free(psf);
    slfm_psf_options_default(&opt);

    /* The result does not depend on the thread count (one work item per source and depth). */
    slfm_psf *one = NULL, *two = NULL;
    opt.threads = 1;
    CHECK(slfm_psf_generate_tuned(&o, &opt, &quick, NULL, &one, NULL) == 0);
    opt.threads = 2;
    CHECK(slfm_psf_generate_tuned(&o, &opt, &quick, NULL, &two, NULL) == 0);
    CHECK(one && two && one->data_len == two->data_len &&
          memcmp(one->data, two->data, sizeof(float) * one->data_len) == 0);
    slfm_psf_free(one);
    slfm_psf_free(two);
    slfm_psf_options_default(&opt);

    /* Bad options are named. */
    opt.threshold = 1.5;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) != 0);
    CHECK_MSG(strstr(slfm_error(), "threshold") != NULL, "%s", slfm_error());
    slfm_psf_options_default(&opt);
    opt.zernike_waves[5] = NAN;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) != 0);
    CHECK_MSG(strstr(slfm_error(), "zernike_waves[5]") != NULL, "%s", slfm_error());
    slfm_psf_options_default(&opt);
    opt.threads = -2;
    CHECK(slfm_psf_generate(&o, &opt, NULL, &psf) != 0);
    CHECK_MSG(strstr(slfm_error(), "threads") != NULL, "%s", slfm_error());
}

int main(int argc, char **argv)
{
    /* "rays": only the 63x-1.4 centroid checks (a separate meson test, so the two halves run in parallel). */
    if (argc > 1 && strcmp(argv[1], "rays") == 0) {
        test_centroids_follow_rays();
        return check_exit();
    }
    test_sampling_validation();
    test_on_axis_focus();
    test_flux_and_reindexing();
    test_centroid_definitions();
    test_symmetries();
    test_convergence();
    test_aberrations();
    test_progress_and_options();
    return check_exit();
}
