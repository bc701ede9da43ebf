# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
  'conv2d' : 'test_conv2d.c',
  'motion_tw' : 'test_motion_tw.c',
  'twnet' : 'test_twnet.c',
  'twnet_model' : 'test_twnet_model.c',
  'conv3d' : 'test_conv3d.c',
  'safetensors' : 'test_safetensors.c',
  'debye' : 'test_debye.c',
  'psf' : 'test_psf.c',
  'psf_io' : 'test_psf_io.c',
  'projector' : ['test_projector.c', 'projector_direct.c'],
  'realign' : 'test_realign.c',
  'calibration' : 'test_calibration.c',
  'sample' : 'test_sample.c',
  'measure' : 'test_measure.c',
  'sim_forward' : 'test_sim_forward.c',
  'metrics' : 'test_metrics.c',
  'ome_tiff' : 'test_ome_tiff.c',
}

test_exes = {}
test_exe_list = []
# C tests that read committed data or models find them through SLFM_SOURCE_ROOT.
c_test_env = environment()
c_test_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
foreach name, src : c_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [recon_dep, sim_dep])
  test_exes += {name : exe}
  test_exe_list += exe
  test(name, exe, suite : 'unit', timeout : 120, env : c_test_env)
endforeach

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
twnet_tool = executable('twnet_tool', 'twnet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += twnet_tool
serenet_tool = executable('serenet_tool', 'serenet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += serenet_tool
metrics_tool = executable('metrics_tool', 'metrics_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += metrics_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_TEST_TWNET_TOOL', twnet_tool.full_path())
pytest_env.set('SLFM_TEST_SERENET_TOOL', serenet_tool.full_path())
pytest_env.set('SLFM_TEST_PSF_IO', test_exes['psf_io'].full_path())
pytest_env.set('SLFM_TEST_DEBYE', test_exes['debye'].full_path())
pytest_env.set('SLFM_TEST_METRICS_TOOL', metrics_tool.full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')
# Spinning OpenMP threads make short parallel loops crawl on a busy 2-core machine (see daemon/slfm.c).
pytest_env.set('OMP_WAIT_POLICY', 'passive')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'twnet_torch' : 'py/test_twnet_torch.py',
  'cli_motion' : 'py/test_cli_motion.py',
  'serenet_torch' : 'py/test_serenet_torch.py',
  'recon_cli' : 'py/test_recon_cli.py',
  'psf_files' : 'py/test_psf_files.py',
  'cli_realign' : 'py/test_cli_realign.py',
  'cli_sim' : 'py/test_cli_sim.py',
  'metrics_skimage' : 'py/test_metrics_skimage.py',
  'ome_tiff_tifffile' : 'py/test_ome_tiff_tifffile.py',
  'cmd_metrics' : 'py/test_cmd_metrics.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach

# Benchmarks (meson benchmark -C build): print figures and a ratio against a baseline run alongside.
bench_env = environment()
bench_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
bench_twnet = executable('bench_twnet', 'bench_twnet.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('twnet', bench_twnet, env : bench_env, timeout : 1200)
# A bounded libFuzzer run of the safetensors parser (clang; skipped where clang lacks libFuzzer).
fuzz_script = find_program('../tools/fuzz_safetensors.sh')
test('fuzz_safetensors', fuzz_script,
  args : ['8', meson.current_build_dir() / 'fuzz-safetensors'],
  suite : 'fuzz',
  timeout : 180)
# Benchmarks: programs that print figures against a baseline measured in the same run (meson benchmark).
bench_projector = executable('bench_projector', 'bench_projector.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('projector', bench_projector, suite : 'bench', timeout : 3600)
bench_realign = executable('bench_realign', 'bench_realign.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('realign', bench_realign, suite : 'bench', timeout : 600)
# Benchmarks (meson test --benchmark / ninja benchmark; never pass/fail on timings).
bench_metrics = executable('bench_metrics', 'bench_metrics.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('metrics', bench_metrics, suite : 'bench', timeout : 600)
