# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
  'metrics' : 'test_metrics.c',
  'ome_tiff' : 'test_ome_tiff.c',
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
}

test_exes = {}
test_exe_list = []
foreach name, src : c_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [recon_dep, sim_dep])
  test_exes += {name : exe}
  test_exe_list += exe
  test(name, exe, suite : 'unit', timeout : 120)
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
# The 63x-1.4 centroid-vs-ray checks of test_psf, run beside its other half.
test('psf_rays', test_exes['psf'], args : ['rays'], suite : 'unit', timeout : 300)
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
projector_tool = executable('projector_tool', 'projector_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += projector_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_TEST_METRICS_TOOL', metrics_tool.full_path())
pytest_env.set('SLFM_TEST_PROJECTOR_TOOL', projector_tool.full_path())
pytest_env.set('SLFM_TEST_PSF_IO', test_exes['psf_io'].full_path())
pytest_env.set('SLFM_TEST_DEBYE', test_exes['debye'].full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'metrics_skimage' : 'py/test_metrics_skimage.py',
  'ome_tiff_tifffile' : 'py/test_ome_tiff_tifffile.py',
  'cmd_metrics' : 'py/test_cmd_metrics.py',
  'devices_cli' : 'py/test_devices_cli.py',
  'projector_torch' : 'py/test_projector_torch.py',
  'psf_files' : 'py/test_psf_files.py',
  'cli_realign' : 'py/test_cli_realign.py',
  'cli_sim' : 'py/test_cli_sim.py',
  'cli_rl' : 'py/test_cli_rl.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach

# Benchmarks: programs that print figures against a baseline measured in the same run (meson benchmark;
# never pass/fail on timings).
bench_metrics = executable('bench_metrics', 'bench_metrics.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('metrics', bench_metrics, suite : 'bench', timeout : 600)
bench_projector = executable('bench_projector', 'bench_projector.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('projector', bench_projector, suite : 'bench', timeout : 3600)
bench_predao = executable('bench_predao', 'bench_predao.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('predao', bench_predao, suite : 'bench', timeout : 600)
bench_realign = executable('bench_realign', 'bench_realign.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('realign', bench_realign, suite : 'bench', timeout : 600)
# RL's quality on simulated acquisitions (tools/rl_showcase.sh drives it): MS-SSIM over iterations,
# bead FWHM, DAO / preDAO shifts against the truth.
rl_quality = executable('rl_quality', 'rl_quality.c', '../daemon/views_input.c',
  include_directories : inc_root, dependencies : [recon_dep])
bench_rl = executable('bench_rl', 'bench_rl.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('rl', bench_rl, suite : 'bench', timeout : 3600)
