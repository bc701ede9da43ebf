# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
  'conv2d' : 'test_conv2d.c',
  'motion_tw' : 'test_motion_tw.c',
  'motion_temporal' : 'test_motion_temporal.c',
  'motion_adaptive' : 'test_motion_adaptive.c',
  'motion_compensated' : 'test_motion_compensated.c',
  'motion_flow' : 'test_motion_flow.c',
  'twnet' : 'test_twnet.c',
  'twnet_model' : 'test_twnet_model.c',
  'metrics' : 'test_metrics.c',
  'ome_tiff' : 'test_ome_tiff.c',
  'conv3d' : 'test_conv3d.c',
  'conv3d_backward' : 'test_conv3d_backward.c',
  'conv3d_bf16' : 'test_conv3d_bf16.c',
  'fserenet_loss' : 'test_fserenet_loss.c',
  'fserenet_margin' : 'test_fserenet_margin.c',
  'safetensors' : 'test_safetensors.c',
  'serenet' : 'test_serenet.c',
  'serenet_train' : 'test_serenet_train.c',
  'nll_mpg' : 'test_nll_mpg.c',
  'projector' : ['test_projector.c', 'projector_direct.c'],
  'predao' : 'test_predao.c',
  'dao' : 'test_dao.c',
  'rl' : 'test_rl.c',
  'rl_dao' : 'test_rl_dao.c',
  'debye' : 'test_debye.c',
  'psf' : 'test_psf.c',
  'psf_io' : 'test_psf_io.c',
  'realign' : 'test_realign.c',
  'calibration' : 'test_calibration.c',
  'sample' : 'test_sample.c',
  'measure' : 'test_measure.c',
  'sim_forward' : 'test_sim_forward.c',
  'scene_extent' : 'test_scene_extent.c',
  'rl_extent' : 'test_rl_extent.c',
  'rl_narrow' : 'test_rl_narrow.c',
  'extremes' : 'test_extremes.c',
}

test_exes = {}
test_exe_list = []
# Spinning OpenMP threads make short parallel loops crawl on a busy 2-core machine (see daemon/slfm.c).
c_test_env = environment()
c_test_env.set('OMP_WAIT_POLICY', 'passive')
c_test_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
foreach name, src : c_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [recon_dep, sim_dep])
  test_exes += {name : exe}
  test_exe_list += exe
  test(name, exe, suite : 'unit', timeout : 120, env : c_test_env)
endforeach

# Device drivers (drivers/): real backends against Aravis's fakes and umockdev, simulated backends.
driver_tests = {
  'frame_id' : 'test_frame_id.c',
  'camera_sim' : 'test_camera_sim.c',
  'camera_aravis_fake' : 'test_camera_aravis_fake.c',
  'camera_aravis_gige' : 'test_camera_aravis_gige.c',
  'gpio_fake' : 'test_gpio_fake.c',
  'galvo_sim' : 'test_galvo_sim.c',
}
foreach name, src : driver_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [drivers_dep])
  test_exes += {name : exe}
  test_exe_list += exe
  test(name, exe, suite : 'drivers', timeout : 60)
endforeach

# Figures, not pass/fail: meson test --benchmark (or run build/tests/bench_camera [seconds]).
bench_camera = executable('bench_camera', 'bench_camera.c',
  include_directories : inc_root, dependencies : [drivers_dep])
benchmark('camera', bench_camera, args : ['3'], suite : 'bench', timeout : 120)

# Real backends against devices emulated with umockdev: these run under umockdev-wrapper (which
# preloads libumockdev-preload; under ASan the preload comes first, so ASan's link-order check is
# relaxed for them). Without umockdev they skip themselves (exit 77).
umockdev_dep = dependency('umockdev-1.0', required : false)
umockdev_wrapper = find_program('umockdev-wrapper', required : false)
umockdev_env = environment()
umockdev_env.append('ASAN_OPTIONS', 'verify_asan_link_order=0', separator : ':')
umockdev_tests = {
  'gpio_gpiod' : 'test_gpio_gpiod.c',
  'galvo_usb' : 'test_galvo_usb.c',
}
if umockdev_dep.found()
  foreach name, src : umockdev_tests
    exe = executable('test_' + name, src,
      include_directories : inc_root,
      dependencies : [drivers_dep, umockdev_dep])
    test_exes += {name : exe}
    test_exe_list += exe
    if umockdev_wrapper.found()
      test(name, umockdev_wrapper, args : [exe], env : umockdev_env, suite : 'drivers', timeout : 60)
    else
      test(name, exe, suite : 'drivers', timeout : 60)
    endif
  endforeach
endif

# meson test --setup valgrind: memcheck with definite leaks as errors; the suppressions are
# reviewed third-party defects (see the file). The umockdev tests run through umockdev-wrapper, a
# shell script, hence --trace-children.
valgrind = find_program('valgrind', required : false)
if valgrind.found()
  add_test_setup('valgrind',
    exe_wrapper : [valgrind, '--quiet', '--error-exitcode=99', '--leak-check=full',
                   '--errors-for-leak-kinds=definite', '--trace-children=yes',
                   '--suppressions=' + meson.current_source_dir() / 'valgrind.supp'],
    timeout_multiplier : 10)
endif
test_http_units = executable('test_http_units', 'test_http_units.c',
  include_directories : inc_root, dependencies : [http_dep])
test('http_units', test_http_units, suite : 'unit', timeout : 120)
test_modes = executable('test_modes', 'test_modes.c',
  include_directories : inc_root, dependencies : [http_dep])
test('modes', test_modes, suite : 'unit', timeout : 60)
test_http_sse = executable('test_http_sse', 'test_http_sse.c',
  include_directories : inc_root, dependencies : [http_dep])
test('http_sse', test_http_sse, suite : 'unit', timeout : 120)

# Load on the HTTP server: a 3-second smoke run in the suite (no request may fail), the full 60-second
# measurement as a benchmark (meson test --benchmark, or run it with --url against slfmd).
bench_http_load = executable('bench_http_load', 'bench_http_load.c',
  include_directories : inc_root, dependencies : [mock_dep])
test('http_load_smoke', bench_http_load, args : ['--seconds', '3', '--status-clients', '20'],
  suite : 'unit', timeout : 120)
benchmark('http_load', bench_http_load, args : ['--seconds', '60'], suite : 'bench', timeout : 300)

# libFuzzer + ASan/UBSan on the router, the JSON bodies and config validation, the TIFF upload reader:
# a bounded run on the committed corpora (tests/fuzz/corpus), SLFM_FUZZ_SECONDS each (default 15).
test('fuzz_http', find_program('fuzz/run_fuzz.sh'),
  args : [meson.project_source_root(), meson.current_build_dir() / 'fuzz-work'],
  suite : 'fuzz', timeout : 600)
# The 63x-1.4 centroid-vs-ray checks of test_psf, run beside its other half.
test('psf_rays', test_exes['psf'], args : ['rays'], suite : 'unit', timeout : 300, env : c_test_env)
# The picture code of the CLI and the live view.
test_mip = executable('test_mip', 'test_mip.c', '../daemon/mip.c', '../daemon/png_image.c',
  include_directories : inc_root, dependencies : [recon_dep, png_dep])
test_exe_list += test_mip
test('mip', test_mip, suite : 'unit', timeout : 60)

# Small programs the Python tests drive.
resample_tool = executable('resample_tool', 'resample_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += resample_tool
metrics_tool = executable('metrics_tool', 'metrics_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += metrics_tool
serenet_tool = executable('serenet_tool', 'serenet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += serenet_tool
projector_tool = executable('projector_tool', 'projector_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += projector_tool
train_tool = executable('train_tool', 'train_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += train_tool
fserenet_tool = executable('fserenet_tool', 'fserenet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += fserenet_tool
twnet_tool = executable('twnet_tool', 'twnet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += twnet_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_TEST_METRICS_TOOL', metrics_tool.full_path())
pytest_env.set('SLFM_TEST_SERENET_TOOL', serenet_tool.full_path())
pytest_env.set('SLFM_TEST_PSF_IO', test_exes['psf_io'].full_path())
pytest_env.set('SLFM_TEST_DEBYE', test_exes['debye'].full_path())
pytest_env.set('SLFM_TEST_PROJECTOR_TOOL', projector_tool.full_path())
pytest_env.set('SLFM_TEST_TRAIN_TOOL', train_tool.full_path())
pytest_env.set('SLFM_TEST_FSERENET_TOOL', fserenet_tool.full_path())
pytest_env.set('SLFM_TEST_TWNET_TOOL', twnet_tool.full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')
pytest_env.set('SLFM_ARTIFACT_DIR', meson.project_build_root() / 'test-artifacts')
# Spinning OpenMP threads make short parallel loops crawl on a busy 2-core machine (see daemon/slfm.c).
pytest_env.set('OMP_WAIT_POLICY', 'passive')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'twnet_torch' : 'py/test_twnet_torch.py',
  'cli_motion' : 'py/test_cli_motion.py',
  'eval_motion' : 'py/test_eval_motion.py',
  'metrics_skimage' : 'py/test_metrics_skimage.py',
  'ome_tiff_tifffile' : 'py/test_ome_tiff_tifffile.py',
  'cmd_metrics' : 'py/test_cmd_metrics.py',
  'devices_cli' : 'py/test_devices_cli.py',
  'http_api' : 'py/test_http_api.py',
  'http_openapi' : 'py/test_http_openapi.py',
  'http_modes' : 'py/test_http_modes.py',
  'http_client_readme' : 'py/test_http_client_readme.py',
  'web_chromium' : 'py/test_web_chromium.py',
  'serenet_torch' : 'py/test_serenet_torch.py',
  'recon_cli' : 'py/test_recon_cli.py',
  'serenet_memory' : 'py/test_serenet_memory.py',
  'convert_checkpoint' : 'py/test_convert_checkpoint.py',
  'psf_files' : 'py/test_psf_files.py',
  'cli_realign' : 'py/test_cli_realign.py',
  'cli_sim' : 'py/test_cli_sim.py',
  'projector_torch' : 'py/test_projector_torch.py',
  'project_cli' : 'py/test_project_cli.py',
  'train_torch' : 'py/test_train_torch.py',
  'train_cli' : 'py/test_train_cli.py',
  'bench_trained_cli' : 'py/test_bench_trained_cli.py',
  'fserenet_torch' : 'py/test_fserenet_torch.py',
  'fserenet_cli' : 'py/test_fserenet_cli.py',
  'cli_rl' : 'py/test_cli_rl.py',
  'bench_trade' : 'py/test_bench_trade.py',
  'fftw_planner_lock' : 'py/test_fftw_planner_lock.py',
  'volume_spectrum' : 'py/test_volume_spectrum.py',
  'eval_motion_combine' : 'py/test_eval_motion_combine.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach

# A volume past 4 GiB through the OME-TIFF writer, crossing its automatic BigTIFF switch, read back by
# tifffile (tests/py/test_bigtiff_threshold.py). It needs ~4.3 GB of memory and writes ~5 GiB to disk
# (SLFM_BIG_TMPDIR, default /var/tmp), so it runs alone, and not in the sanitizer build (whose shadow
# memory would add gigabytes and whose slowdown would take minutes).
if get_option('b_sanitize') == 'none'
  test('py_bigtiff_threshold', python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files('py/test_bigtiff_threshold.py')],
    env : pytest_env,
    depends : [metrics_tool],
    suite : 'python',
    is_parallel : false,
    timeout : 300)
endif

# Benchmarks (meson test --benchmark / ninja benchmark; never pass/fail on timings).
bench_scene_extent = executable('bench_scene_extent', 'bench_scene_extent.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('scene_extent', bench_scene_extent, args : ['3'], suite : 'bench', timeout : 600, env : c_test_env)
bench_metrics = executable('bench_metrics', 'bench_metrics.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('metrics', bench_metrics, suite : 'bench', timeout : 600)
# TW-Net speed against torch (tests/py/bench_twnet_torch.py) on one light field (`meson test -C build --benchmark twnet`).
bench_env = environment()
bench_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
bench_twnet = executable('bench_twnet', 'bench_twnet.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('twnet', bench_twnet, env : bench_env, suite : 'bench', timeout : 1200)
# A bounded libFuzzer run of the safetensors parser (clang; skipped where clang lacks libFuzzer).
fuzz_script = find_program('../tools/fuzz_safetensors.sh')
test('fuzz_safetensors', fuzz_script,
  args : ['8', meson.current_build_dir() / 'fuzz-safetensors'],
  suite : 'fuzz',
  timeout : 180)

# Benchmarks (`meson test -C build --benchmark`): figures and ratios against baselines measured in the
# same run, never pass/fail on timing.
benchmark('serenet', slfm_exe, args : ['bench', 'serenet'], timeout : 600)
benchmark('conv3d', slfm_exe, args : ['bench', 'conv3d'], timeout : 600)
# Benchmarks (programs that print figures; `meson test -C build --benchmark`).
bench_psf = executable('bench_psf', 'bench_psf.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('psf', bench_psf, timeout : 1800)
# Benchmarks: programs that print figures against a baseline measured in the same run (meson benchmark).
bench_projector = executable('bench_projector', 'bench_projector.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('projector', bench_projector, suite : 'bench', timeout : 3600)
bench_realign = executable('bench_realign', 'bench_realign.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('realign', bench_realign, suite : 'bench', timeout : 600)
# Benchmarks: programs that print figures against a baseline measured in the same run
# (`meson test -C build --benchmark`).
bench_predao = executable('bench_predao', 'bench_predao.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('predao', bench_predao, suite : 'bench', timeout : 600)
bench_rl = executable('bench_rl', 'bench_rl.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('rl', bench_rl, suite : 'bench', timeout : 3600)
# Time against MS-SSIM over RL iterations, with and without DAO / preDAO, on one simulated aberrated
# acquisition (daemon/cmd_bench_rl.c; the PSFs are generated into the user cache on first use).
benchmark('rl_quality', slfm_exe, args : ['bench', 'rl'], suite : 'bench', timeout : 3600)
# RL's quality on simulated acquisitions (tools/rl_showcase.sh drives it): MS-SSIM over iterations,
# bead FWHM, DAO / preDAO shifts against the truth.
rl_quality = executable('rl_quality', 'rl_quality.c', '../daemon/views_input.c', '../daemon/rl_assess.c',
  include_directories : inc_root, dependencies : [recon_dep])
bench_psf_io = executable('bench_psf_io', 'bench_psf_io.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('psf_io', bench_psf_io, args : ['--loads', '2'], timeout : 1800)

# slfmd's core (daemon/): ring, scan synchronisation, recorder, pipeline, faults, systemd.
subdir('slfmd')
