# The reconstruction library: optics, PSF, projectors, RL/DAO, networks, training, metrics.
# Depends on nothing else of ours.
recon_sources = files(
  'error.c',
  'fileio.c',
  'json_util.c',
  'fft2r.c',
  'huge_alloc.c',
  'lenslet_calibration.c',
  'lenslet_grid.c',
  'optics.c',
  'dao.c',
  'predao.c',
  'shift_field.c',
  'warp.c',
  'xcorr.c',
  'otf_cache.c',
  'projector.c',
  'psf_core.c',
  'rl.c',
  'psf_symmetry.c',
  'realign.c',
  'resample.c',
  'rng.c',
  'array_util.c',
  'adam.c',
  'bead_fwhm.c',
  'information.c',
  'metrics_basic.c',
  'ms_ssim.c',
  'quality_scaled.c',
  'ome_tiff.c',
  'reprojection.c',
  'reprojection_projector.c',
  'ssim.c',
  'centroids.c',
  'conv3d.c',
  'conv3d_backward.c',
  'conv3d_bf16.c',
  'depth_decompose.c',
  'safetensors.c',
  'serenet.c',
  'serenet_io.c',
  'scene_extent.c',
  'rl_extent.c',
  'nll_mpg.c',
  'noise_estimate.c',
  'serenet_backward.c',
  'serenet_train.c',
  'fserenet.c',
  'fserenet_io.c',
  'serenet_train_data.c',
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
  'motion_tw.c',
  'box_filter.c',
  'motion_temporal.c',
  'motion_adaptive.c',
  'motion_compensated.c',
  'motion_flow.c',
  'conv2d.c',
  'nn2d.c',
  'twnet.c',
  'twnet_train.c',
  'motion.c',
  'volume_read.c',
)

recon_sources += files('conv3d_dnnl.c')

recon_deps = [m_dep, openmp_dep, threads_dep, fftw_dep, fftw_omp_dep, tiff_dep, deflate_dep, jansson_dep]
# oneDNN: the alternative conv3d backend `slfm bench conv3d` compares against (no pkg-config file).
dnnl_dep = cc.find_library('dnnl', required : false)
recon_c_args = []
if dnnl_dep.found() and cc.has_header('oneapi/dnnl/dnnl.h')
  recon_deps += dnnl_dep
  recon_c_args += '-DSLFM_HAVE_DNNL'
endif

# The convolution kernels need FMA contraction (acc += x * w -> vfmadd), which ISO C mode turns off.
conv_kernels_lib = static_library('slfmconvkernels', files('conv3d_kernels.c', 'fma_peak.c'),
  include_directories : inc_root,
  c_args : ['-ffp-contract=fast'],
  dependencies : [openmp_dep])

recon_lib = static_library('slfmrecon', recon_sources,
  include_directories : inc_root,
  c_args : recon_c_args,
  link_whole : conv_kernels_lib,
  dependencies : recon_deps)

recon_dep = declare_dependency(link_with : recon_lib,
  include_directories : inc_root,
  dependencies : recon_deps)
