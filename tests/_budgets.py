"""Settings shared by the command-line tests."""

# A training budget of seconds: short episodes, few steps, small batches.
TINY = [
    "--total-swarm-steps",
    "240",
    "--episode-steps",
    "40",
    "--learning-starts",
    "80",
    "--n-envs",
    "2",
    "--batch-size",
    "32",
    "--buffer-size",
    "2000",
    "--train-every",
    "16",
    "--target-update-every",
    "64",
]
