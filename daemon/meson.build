# slfm (offline command line) and slfmd (the rig daemon).
cli_sources = files(
  'slfm.c',
  'cli_util.c',
  'progress.c',
  'cmd_metrics.c',
  'cmd_optics.c',
  'cmd_recon.c',
  'cmd_bench.c',
  'cmd_motion.c',
  'cmd_train_twnet.c',
  'motion_sim.c',
  'cmd_eval_motion.c',
  'cmd_psf.c',
  'cmd_demo.c',
  'cmd_realign.c',
  'cmd_sim.c',
  'mip.c',
  'png_image.c',
  'psf_cache.c',
  'sim_run.c',
)

slfm_exe = executable('slfm', cli_sources,
  include_directories : inc_root,
  c_args : ['-DSLFM_VERSION="' + meson.project_version() + '"'],
  dependencies : [recon_dep, sim_dep, png_dep],
  install : true)
