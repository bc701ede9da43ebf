# Sample and measurement simulators. Uses recon's public headers only.
sim_sources = files(
  'aberration.c',
  'forward.c',
  'measure.c',
  'motion.c',
  'sample.c',
  'train_source.c',
)

sim_lib = static_library('slfmsim', sim_sources,
  include_directories : inc_root,
  dependencies : [recon_dep])

sim_dep = declare_dependency(link_with : sim_lib,
  include_directories : inc_root,
  dependencies : [recon_dep])
