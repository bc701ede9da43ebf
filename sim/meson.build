# Sample and measurement simulators. Uses recon's public headers.
# (The simulator sources are added here as they land; until then sim_dep is recon alone.)
sim_dep = declare_dependency(dependencies : [recon_dep])
