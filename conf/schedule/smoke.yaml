# A tiny schedule for smoke tests and trying things out (seconds per run).
initial: 40
per_iteration: 20
keep: 40
iterations: 3
eval_contexts: 10
eval_every: 1
