# Paper Sec. V, hole reaching (also for its toolbox variant hole_toolbox): 3000 initial samples,
# 600 per iteration, keep the last 3000, 500 iterations.
initial: 3000
per_iteration: 600
keep: 3000
iterations: 500
eval_contexts: 100
eval_every: 1
