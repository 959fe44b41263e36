"""The doctests of the modules: those of the optional BenchMARL extra are left out where it is not installed."""

import importlib.util

collect_ignore = [
    path
    for path, needs in (
        ("surveillance_env/torchrl_env.py", "torchrl"),
        ("experiments/benchmarl_tasks.py", "benchmarl"),
    )
    if importlib.util.find_spec(needs) is None
]
