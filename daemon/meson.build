# slfm (offline command line) and slfmd (the rig daemon).
cli_sources = files(
  'slfm.c',
  'cli_util.c',
  'progress.c',
  'cmd_metrics.c',
  'cmd_optics.c',
  'cmd_devices.c',
  'cmd_psf.c',
  'cmd_predao.c',
  'cmd_recon.c',
  'cmd_recon_rl.c',
  'views_input.c',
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
  dependencies : [recon_dep, sim_dep, drivers_dep, png_dep],
  install : true)
