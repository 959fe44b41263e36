"""Multi-agent deep RL for swarms of fixed-wing drones monitoring wildfires and floods."""

from pathlib import Path

from setuptools import find_packages, setup

here = Path(__file__).parent
version = {}
for line in (here / "surveillance_env" / "__init__.py").read_text().splitlines():
    if line.startswith("__version__"):
        version["v"] = line.split("=")[1].strip().strip('"')

setup(
    name="drone-swarm-surveillance",
    version=version["v"],
    description=(
        "Swarms of fixed-wing drones that learn, with multi-agent DQN and DRQN, to monitor "
        "wildfires and floods (PettingZoo + Landlab environments, Stable-Baselines3 algorithms)"
    ),
    long_description=(here / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    python_requires=">=3.10",
    packages=find_packages(include=["surveillance_env*", "algorithms*", "experiments*"]),
    package_data={"surveillance_env": ["py.typed"], "algorithms": ["py.typed"], "experiments": ["py.typed"]},
    install_requires=[
        "numpy>=1.26",
        "scipy>=1.11",
        "numba>=0.59",
        "gymnasium>=1.0",
        "pettingzoo>=1.24",
        "landlab>=2.9",
        "requireit<0.9; python_version < '3.12'",
        "torch>=2.2",
        "stable-baselines3>=2.3",
        "onnx>=1.16",
        "onnxruntime>=1.18",
        "onnxscript>=0.2",
        "pandas>=2.0",
        "matplotlib>=3.8",
        "imageio>=2.30",
        "tensorboard>=2.15",
        "tqdm>=4.66",
    ],
    extras_require={
        "test": ["pytest>=8", "pytest-timeout>=2", "pytest-xdist>=3", "ruff>=0.5"],
        # sweeps on a local Ray or a Ray cluster: python -m experiments sweep ... --backend ray
        "cluster": ["ray>=2.40"],
        # the documentation site (docs/) and its browser test (Chromium from the system's packages)
        "docs": [
            "sphinx>=9.0",
            "furo",
            "myst-parser>=4",
            "numpydoc>=1.8",
            "sphinx-copybutton",
            "websocket-client>=1.8",
        ],
        # the wildfire and flood tasks in BenchMARL (MAPPO, IPPO, QMIX, VDN, ...): experiments.benchmarl_tasks
        "benchmarl": ["benchmarl>=1.5.2", "torchrl>=0.11,<0.12"],
    },
    classifiers=[
        "Programming Language :: Python :: 3",
        "Topic :: Scientific/Engineering :: Artificial Intelligence",
    ],
)
