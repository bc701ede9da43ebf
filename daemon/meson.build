# slfm (offline command line) and slfmd (the rig daemon).
cli_sources = files(
  'slfm.c',
  'cli_util.c',
  'progress.c',
  'cmd_optics.c',
  'cmd_psf.c',
  'cmd_project.c',
)

slfm_exe = executable('slfm', cli_sources,
  include_directories : inc_root,
  c_args : ['-DSLFM_VERSION="' + meson.project_version() + '"'],
  dependencies : [recon_dep, sim_dep, png_dep],
  install : true)
