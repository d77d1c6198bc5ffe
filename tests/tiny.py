"""Settings shared by tests that run whole meta-episodes."""

# 2 members, 200-step Pendulum episodes: the start evaluation and about 2 generations.
TINY_META_EPISODE = dict(
    task="Pendulum-v1",
    population_size=2,
    hidden_sizes=[8],
    min_eval_steps=50,
    budget=1200,
    train_fraction=0.05,
    min_train_steps=20,
)
