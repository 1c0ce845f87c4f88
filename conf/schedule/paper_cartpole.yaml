# Paper Sec. V, cart-pole: 300 initial samples, 60 per iteration, keep the last 300.
# The paper gives no iteration count; 100 iterations (6,240 rollouts) is where the learning
# curves of the hybrid and memory learners have saturated (see README, "Choices").
initial: 300
per_iteration: 60
keep: 300
iterations: 100
eval_contexts: 100
eval_every: 1
