# Demo schedule of the synthetic quadratic task (no paper counterpart): the cart-pole sizes.
initial: 300
per_iteration: 60
keep: 300
iterations: 30
eval_contexts: 100
eval_every: 1
