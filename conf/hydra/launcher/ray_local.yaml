# A Ray instance started for the sweep on this machine, on loopback only, e.g.
#   npss-run -m hydra/launcher=ray_local hydra.launcher.ray.init.num_cpus=2 learner=eager,memory
# Needs the ray extra: pip install -e ".[ray]".
defaults:
  - ray
ray:
  init:
    address: null
    num_cpus: 2
    _node_ip_address: 127.0.0.1
    include_dashboard: false
  remote:
    num_cpus: 1
