# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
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

test_http_units = executable('test_http_units', 'test_http_units.c',
  include_directories : inc_root, dependencies : [http_dep])
test('http_units', test_http_units, suite : 'unit', timeout : 120)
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

# Small programs the Python tests drive.
resample_tool = executable('resample_tool', 'resample_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += resample_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')
pytest_env.set('SLFM_ARTIFACT_DIR', meson.project_build_root() / 'test-artifacts')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'http_api' : 'py/test_http_api.py',
  'http_openapi' : 'py/test_http_openapi.py',
  'http_client_readme' : 'py/test_http_client_readme.py',
  'web_chromium' : 'py/test_web_chromium.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach
