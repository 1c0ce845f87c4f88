# An existing Ray cluster: its address from RAY_ADDRESS (default "auto": the cluster this machine
# belongs to), e.g.
#   RAY_ADDRESS=ray://head-node:10001 npss-run -m hydra/launcher=ray_cluster learner=eager,memory
# Each job asks for remote.num_cpus CPUs. Needs the ray extra: pip install -e ".[ray]".
defaults:
  - ray
ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}
  remote:
    num_cpus: 2
