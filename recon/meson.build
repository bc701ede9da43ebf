# The reconstruction library: optics, PSF, projectors, RL/DAO, networks, training, metrics.
# Depends on nothing else of ours.
recon_sources = files(
  'error.c',
  'fileio.c',
  'json_util.c',
  'optics.c',
  'psf_core.c',
  'resample.c',
  'rng.c',
  'array_util.c',
  'bead_fwhm.c',
  'information.c',
  'metrics_basic.c',
  'ms_ssim.c',
  'ome_tiff.c',
  'reprojection.c',
  'reprojection_projector.c',
  'ssim.c',
  'centroids.c',
  'debye.c',
  'fft_util.c',
  'mla.c',
  'propagate.c',
  'psf_generate.c',
  'psf_io.c',
  'pupil_field.c',
  'zernike.c',
  'tiff_io.c',
  'views.c',
  'volume_read.c',
)

recon_deps = [m_dep, openmp_dep, threads_dep, fftw_dep, fftw_omp_dep, tiff_dep, jansson_dep]

recon_lib = static_library('slfmrecon', recon_sources,
  include_directories : inc_root,
  dependencies : recon_deps)

recon_dep = declare_dependency(link_with : recon_lib,
  include_directories : inc_root,
  dependencies : recon_deps)
