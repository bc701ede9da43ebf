# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
  'conv3d' : 'test_conv3d.c',
  'safetensors' : 'test_safetensors.c',
  'serenet' : 'test_serenet.c',
  'debye' : 'test_debye.c',
  'psf' : 'test_psf.c',
  'psf_io' : 'test_psf_io.c',
}

test_exes = {}
test_exe_list = []
# Spinning OpenMP threads make short parallel loops crawl on a busy 2-core machine (see daemon/slfm.c).
c_test_env = environment()
c_test_env.set('OMP_WAIT_POLICY', 'passive')
foreach name, src : c_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [recon_dep, sim_dep])
  test_exes += {name : exe}
  test_exe_list += exe
  test(name, exe, suite : 'unit', timeout : 120, env : c_test_env)
endforeach

# The 63x-1.4 centroid-vs-ray checks of test_psf, run beside its other half.
test('psf_rays', test_exes['psf'], args : ['rays'], suite : 'unit', timeout : 300, env : c_test_env)

# Small programs the Python tests drive.
resample_tool = executable('resample_tool', 'resample_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += resample_tool
serenet_tool = executable('serenet_tool', 'serenet_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += serenet_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_TEST_SERENET_TOOL', serenet_tool.full_path())
pytest_env.set('SLFM_TEST_PSF_IO', test_exes['psf_io'].full_path())
pytest_env.set('SLFM_TEST_DEBYE', test_exes['debye'].full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')
# Spinning OpenMP threads make short parallel loops crawl on a busy 2-core machine (see daemon/slfm.c).
pytest_env.set('OMP_WAIT_POLICY', 'passive')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'serenet_torch' : 'py/test_serenet_torch.py',
  'recon_cli' : 'py/test_recon_cli.py',
  'serenet_memory' : 'py/test_serenet_memory.py',
  'convert_checkpoint' : 'py/test_convert_checkpoint.py',
  'psf_files' : 'py/test_psf_files.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach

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
