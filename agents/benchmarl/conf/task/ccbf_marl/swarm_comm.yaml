# BenchMARL task config of agents.benchmarl.SwarmCommTask.SWARM_COMM (task=ccbf_marl/swarm_comm): the keywords of
# agents.SwarmTorchRLEnv (the shield) and of swarm_comm_v0 (the env). BenchMARL's n_envs_per_worker
# sets the batch (swarm copies); max_cycles is the episode length BenchMARL evaluates over.
n_robots: 8
max_cycles: 400
comm_model: disk
shield: sampled
gamma: 5.0
k_L: 5.0
intervention_penalty: 0.0
