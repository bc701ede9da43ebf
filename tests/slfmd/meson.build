# slfmd's core (daemon/): ring, scan synchronisation, config, recorder, faults on the simulated rig,
# the program under systemd's protocols, and the systemd/ files. Suite 'daemon'.
daemon_tests = {
  'ring' : '../test_ring.c',
  'scan_sync' : '../test_scan_sync.c',
  'config' : '../test_config.c',
  'raw_tiff' : '../test_raw_tiff.c',
  'pipeline' : '../test_pipeline.c',
  'heartbeat' : '../test_heartbeat.c',
  'model_files' : '../test_model_files.c',
  'notify' : '../test_notify.c',
  'psf_shared' : '../test_psf_shared.c',
}
foreach name, src : daemon_tests
  exe = executable('test_' + name, src,
    include_directories : inc_root,
    dependencies : [core_dep, tiff_dep])
  test_exes += {name : exe}
  test(name, exe, suite : 'daemon', timeout : 120)
endforeach
# The core on the simulated rig with injected faults, one test per fault (test_core_faults.c).
test_core_faults = executable('test_core_faults', '../test_core_faults.c',
  include_directories : inc_root, dependencies : [core_dep, tiff_dep])
foreach fault : ['clean', 'stall', 'bad_status', 'drop_dup', 'lost_dup', 'galvo_unplug', 'overflow_stop', 'overflow_drop',
                 'external', 'disk_full']
  test('core_' + fault, test_core_faults, args : [fault], suite : 'daemon', timeout : 120)
endforeach
# slfmd the program, as systemd runs it: READY=1, periodic WATCHDOG=1, SIGHUP reloads, SIGTERM drains.
test_slfmd_notify = executable('test_slfmd_notify', '../test_slfmd_notify.c',
  include_directories : inc_root, dependencies : [core_dep, tiff_dep])
test('slfmd_notify', test_slfmd_notify, args : [slfmd_exe.full_path()], depends : [slfmd_exe],
  suite : 'daemon', timeout : 180, is_parallel : false)
# The same with a service manager that stops reading (its queue full): slfmd must still reload and exit.
test('slfmd_notify_full_queue', test_slfmd_notify, args : [slfmd_exe.full_path(), 'full-queue'],
  depends : [slfmd_exe], suite : 'daemon', timeout : 180, is_parallel : false)
# systemd/: systemd-analyze verify and security (exposure <= 3.0), sysusers, tmpfiles, udev rules.
test('systemd_units', find_program('../test_systemd_units.sh'),
  args : [meson.project_source_root(), slfmd_exe.full_path()], depends : [slfmd_exe],
  suite : 'daemon', timeout : 120)
# The light-field simulator as the simulated camera's frame source (the PSF of all views is generated
# once per build tree into psf-cache/).
test_sim_lightfield = executable('test_sim_lightfield', '../test_sim_lightfield.c',
  include_directories : inc_root, dependencies : [core_dep, tiff_dep])
lightfield_env = environment()
lightfield_env.set('SLFM_TEST_PSF_CACHE', meson.current_build_dir() / 'psf-cache')
test('sim_lightfield', test_sim_lightfield, env : lightfield_env, suite : 'daemon', timeout : 300)
# Figures, not pass/fail (meson test -C build --benchmark --suite slfmd-bench, or build/tests/slfmd/bench_slfmd).
bench_slfmd = executable('bench_slfmd', '../bench_slfmd.c',
  include_directories : inc_root, dependencies : [core_dep, tiff_dep])
benchmark('slfmd_stream', bench_slfmd, args : ['stream', '60'], suite : 'slfmd-bench', timeout : 600)
benchmark('slfmd_fake', bench_slfmd, args : ['fake', '20'], suite : 'slfmd-bench', timeout : 600)
benchmark('slfmd_latency', bench_slfmd, args : ['latency', '5'], suite : 'slfmd-bench', timeout : 3600,
  env : ['SLFM_BENCH_CACHE=' + meson.current_build_dir() / 'bench-cache'])
benchmark('slfmd_motion', bench_slfmd, args : ['motion', '60', '51', '2'], suite : 'slfmd-bench', timeout : 1800,
  env : ['SLFM_SOURCE_ROOT=' + meson.project_source_root()])
# slfmd's recordings through independent readers (tifffile, numpy) and its status against the OpenAPI spec.
slfmd_py_env = environment()
slfmd_py_env.set('SLFMD_BIN', slfmd_exe.full_path())
slfmd_py_env.set('SLFM_SOURCE_ROOT', meson.project_source_root())
slfmd_py_env.set('PYTHONDONTWRITEBYTECODE', '1')
test('py_slfmd_recording', python3,
  args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', files('../py/test_slfmd_recording.py')],
  env : slfmd_py_env, depends : [slfmd_exe], suite : 'python', timeout : 120)
# The README's first command: slfmd --sim with its shipped defaults (a smaller field), volumes flowing.
test('py_slfmd_sim', python3,
  args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-s', files('../py/test_slfmd_sim.py')],
  env : slfmd_py_env, depends : [slfmd_exe], suite : 'python', timeout : 180)
# The HTTP API suite (tests/py/test_http_api.py) against a running slfmd --sim rather than the mock.
slfmd_api_env = slfmd_py_env
slfmd_api_env.set('SLFM_BIN', slfm_exe.full_path())
test('py_http_api_slfmd', python3,
  args : ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-s', files('../py/test_http_api_slfmd.py')],
  env : slfmd_api_env, depends : [slfmd_exe, slfm_exe], suite : 'python', timeout : 300)
