project('slfm', 'c',
  version : '0.1.0',
  license : 'MIT',
  meson_version : '>=1.0',
  default_options : [
    'c_std=c17',
    'warning_level=2',
    'werror=true',
    'optimization=3',
    'debug=true',
    'b_ndebug=false',
  ])

cc = meson.get_compiler('c')
# POSIX/GNU interfaces (clock_gettime, pthread, strdup, ...) are used throughout.
add_project_arguments('-D_GNU_SOURCE', '-fno-math-errno', language : 'c')

m_dep = cc.find_library('m')
openmp_dep = dependency('openmp')
threads_dep = dependency('threads')
fftw_dep = dependency('fftw3f')
# Debian ships no pkg-config file for the OpenMP-threaded FFTW.
fftw_omp_dep = cc.find_library('fftw3f_omp')
tiff_dep = dependency('libtiff-4')
# Deflate of TIFF strips on several threads (libtiff itself uses it too, one strip at a time).
deflate_dep = dependency('libdeflate')
jansson_dep = dependency('jansson')
png_dep = dependency('libpng')

python3 = find_program('/usr/bin/python3')

inc_root = include_directories('.')

subdir('recon')
subdir('sim')
subdir('drivers')
subdir('daemon')
subdir('tests')
