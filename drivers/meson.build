# Camera, galvo and GPIO behind small interfaces, each with a real and a simulated backend.
# Uses recon's public headers only (recon/error.h); never sim/ or daemon/.
aravis_dep = dependency('aravis-0.8')
glib_dep = dependency('glib-2.0')
gobject_dep = dependency('gobject-2.0')
gio_dep = dependency('gio-2.0')
gpiod_dep = dependency('libgpiod')
libusb_dep = dependency('libusb-1.0')

drivers_sources = files(
  'frame_id.c',
  'camera.c',
  'pixel_format.c',
  'camera_sim.c',
  'camera_aravis.c',
  'test_pattern.c',
  'gpio.c',
  'gpio_gpiod.c',
  'gpio_fake.c',
  'galvo.c',
  'galvo_proto.c',
  'galvo_model.c',
  'galvo_sim.c',
  'galvo_usb.c',
)

drivers_deps = [recon_dep, threads_dep, m_dep, aravis_dep, glib_dep, gobject_dep, gio_dep,
  gpiod_dep, libusb_dep]

drivers_lib = static_library('slfmdrivers', drivers_sources,
  include_directories : inc_root,
  dependencies : drivers_deps)

drivers_dep = declare_dependency(link_with : drivers_lib,
  include_directories : inc_root,
  dependencies : drivers_deps)
