# Unit and integration tests. C tests exit 0 (pass), 77 (skip) or nonzero (fail); Python tests run
# under Debian's /usr/bin/python3 with pytest.
c_tests = {
  'views' : 'test_views.c',
  'optics' : 'test_optics.c',
  'tiff' : 'test_tiff.c',
  'resample' : 'test_resample.c',
  'projector' : ['test_projector.c', 'projector_direct.c'],
  'debye' : 'test_debye.c',
  'psf' : 'test_psf.c',
  'psf_io' : 'test_psf_io.c',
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

# The 63x-1.4 centroid-vs-ray checks of test_psf, run beside its other half.
test('psf_rays', test_exes['psf'], args : ['rays'], suite : 'unit', timeout : 300)

# Small programs the Python tests drive.
resample_tool = executable('resample_tool', 'resample_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += resample_tool
projector_tool = executable('projector_tool', 'projector_tool.c',
  include_directories : inc_root, dependencies : [recon_dep])
test_exe_list += projector_tool

pytest_env = environment()
pytest_env.set('SLFM_BIN', slfm_exe.full_path())
pytest_env.set('SLFM_TEST_TIFF', test_exes['tiff'].full_path())
pytest_env.set('SLFM_TEST_RESAMPLE_TOOL', resample_tool.full_path())
pytest_env.set('SLFM_TEST_PROJECTOR_TOOL', projector_tool.full_path())
pytest_env.set('SLFM_TEST_PSF_IO', test_exes['psf_io'].full_path())
pytest_env.set('SLFM_TEST_DEBYE', test_exes['debye'].full_path())
pytest_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
pytest_env.set('PYTHONDONTWRITEBYTECODE', '1')

py_tests = {
  'tiff_tifffile' : 'py/test_tiff_tifffile.py',
  'resample_torch' : 'py/test_resample_torch.py',
  'projector_torch' : 'py/test_projector_torch.py',
  'psf_files' : 'py/test_psf_files.py',
  'project_cli' : 'py/test_project_cli.py',
}
foreach name, script : py_tests
  test('py_' + name, python3,
    args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files(script)],
    env : pytest_env,
    depends : [slfm_exe] + test_exe_list,
    suite : 'python',
    timeout : 300)
endforeach

# Benchmarks: programs that print figures against a baseline measured in the same run
# (`meson test -C build --benchmark`).
bench_projector = executable('bench_projector', 'bench_projector.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('projector', bench_projector, suite : 'bench', timeout : 3600)
bench_psf = executable('bench_psf', 'bench_psf.c',
  include_directories : inc_root, dependencies : [recon_dep])
benchmark('psf', bench_psf, timeout : 1800)
