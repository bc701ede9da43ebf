# slfm (offline command line) and slfmd (the rig daemon).
microhttpd_dep = dependency('libmicrohttpd', version : '>=0.9.75')

# The embedded files: the live-view page and the OpenAPI spec, as a C table (tools/embed_files.py).
web_files = files('../web/index.html', '../web/app.js', '../web/style.css')
openapi_file = files('../proto/openapi.json')
web_assets_c = custom_target('web_assets',
  input : [web_files, openapi_file],
  output : 'web_assets.c',
  command : [python3, files('../tools/embed_files.py'), '@OUTPUT@',
             'index.html=@INPUT0@', 'app.js=@INPUT1@', 'style.css=@INPUT2@', 'openapi.json=@INPUT3@'])

# The HTTP layer and the api.h objects the daemon core shares with it.
http_sources = files(
  'api.c',
  'modes.c',
  'event_bus.c',
  'histogram.c',
  'volume_store.c',
  'http_buf.c',
  'http_routes.c',
  'http_security.c',
  'http_json.c',
  'http_upload.c',
  'http_volume.c',
  'http_image.c',
  'http_metrics.c',
  'http_sse.c',
  'http_static.c',
  'http_respond.c',
  'http_handlers.c',
  'http_server.c',
)
http_lib = static_library('slfmdhttp', http_sources, web_assets_c,
  include_directories : inc_root,
  dependencies : [recon_dep, microhttpd_dep, png_dep, jansson_dep, threads_dep, m_dep])
http_dep = declare_dependency(link_with : http_lib, include_directories : inc_root,
  dependencies : [recon_dep, microhttpd_dep, png_dep, jansson_dep, threads_dep, m_dep])

# The simulated rig behind api.h (tests, slfm serve-mock, the load benchmark).
mock_lib = static_library('slfmdmock', 'api_mock.c',
  include_directories : inc_root, dependencies : [http_dep])
mock_dep = declare_dependency(link_with : mock_lib, dependencies : [http_dep])

cli_sources = files(
  'slfm.c',
  'cli_util.c',
  'progress.c',
  'cmd_metrics.c',
  'cmd_optics.c',
  'cmd_devices.c',
  'cmd_serve_mock.c',
  'cmd_recon.c',
  'cmd_bench.c',
  'cmd_bench_trained.c',
  'cmd_motion.c',
  'cmd_train_twnet.c',
  'motion_sim.c',
  'cmd_eval_motion.c',
  'eval_motion_case.c',
  'eval_motion_volumes.c',
  'cmd_bench_trade.c',
  'cmd_bench_rl.c',
  'sim_dataset.c',
  'rl_assess.c',
  'cmd_psf.c',
  'cmd_predao.c',
  'cmd_recon_rl.c',
  'views_input.c',
  'cmd_demo.c',
  'cmd_realign.c',
  'cmd_sim.c',
  'mip.c',
  'png_image.c',
  'psf_cache.c',
  'sim_run.c',
  'cmd_project.c',
  'cmd_train.c',
  'cmd_train_axial.c',
  'cmd_noise_estimate.c',
  'loss_plot.c',
)

slfm_exe = executable('slfm', cli_sources,
  include_directories : inc_root,
  c_args : ['-DSLFM_VERSION="' + meson.project_version() + '"'],
  dependencies : [recon_dep, sim_dep, drivers_dep, png_dep, mock_dep],
  install : true)

# slfmd's core: devices, scan synchronisation, ring, recorder, pipeline, status (docs/slfmd.md).
systemd_dep = dependency('libsystemd')
core_sources = files(
  'log.c',
  'notify.c',
  'heartbeat.c',
  'ring.c',
  'scan_sync.c',
  'config.c',
  'raw_tiff.c',
  'counters.c',
  'rig.c',
  'galvo_monitor.c',
  'acquisition.c',
  'recorder.c',
  'stages.c',
  'pipeline.c',
  'core.c',
  'psf_cache.c',
  'psf_shared.c',
  'model_files.c',
  'sim_source.c',
)
# Stages over modules that land on main separately: built once recon/ has them.
fs = import('fs')
core_args = []
# Where "auto" model settings look (daemon/model_files.h): the source tree's models/ and the installed ones.
model_dir_args = ['-DSLFM_SOURCE_MODELS_DIR="' + meson.project_source_root() / 'models' + '"',
                  '-DSLFM_INSTALLED_MODELS_DIR="' + get_option('prefix') / get_option('datadir') / 'slfm' / 'models' + '"']
foreach stage : [['motion', 'SLFMD_HAVE_MOTION'], ['predao', 'SLFMD_HAVE_PREDAO'], ['rl', 'SLFMD_HAVE_RL']]
  if fs.exists(meson.project_source_root() / 'recon' / (stage[0] + '.h'))
    core_sources += files('stage_' + stage[0] + '.c')
    core_args += '-D' + stage[1]
  endif
endforeach
core_sources += files('stage_views.c')
core_lib = static_library('slfmdcore', core_sources,
  include_directories : inc_root,
  c_args : core_args + model_dir_args,
  dependencies : [recon_dep, sim_dep, drivers_dep, http_dep, systemd_dep, jansson_dep, threads_dep, m_dep])
core_dep = declare_dependency(link_with : core_lib, include_directories : inc_root, compile_args : core_args,
  dependencies : [recon_dep, sim_dep, drivers_dep, http_dep, systemd_dep, jansson_dep, threads_dep, m_dep])

slfmd_exe = executable('slfmd', 'slfmd.c',
  include_directories : inc_root,
  c_args : ['-DSLFM_VERSION="' + meson.project_version() + '"'],
  dependencies : [core_dep],
  install : true,
  install_dir : get_option('sbindir'))
