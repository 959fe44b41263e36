import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # Landlab's OpenMP threads are slower on small machines
os.environ.setdefault("MPLBACKEND", "Agg")

# Imported after the settings above, which must come before any numeric library loads.
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def one_torch_thread():
    """Run the test with one torch thread, restoring the count after it.

    The networks of the algorithm tests are small: one thread is as fast and
    leaves the other core to the next job. A module opts in with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    import torch as th

    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


def _random_obs(
    batch: int, image_shape: tuple[int, ...] = (1, 10, 16), n_features: int = 5, seed: int = 0
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 2, (batch, *image_shape)).astype(np.uint8),
        "features": rng.normal(size=(batch, n_features)).astype(np.float32),
    }


@pytest.fixture
def random_obs() -> Callable[..., dict[str, np.ndarray]]:
    """``random_obs(batch, image_shape=(1, 10, 16), n_features=5, seed=0)``: a batch of swarm observations.

    Images of independent 0/1 pixels (uint8) and standard normal features
    (float32; 5 is the length for 2 drones), from
    ``numpy.random.default_rng(seed)``.
    """
    return _random_obs


def _rewrite_model_file(src, dst, edit_header=None, members=None):
    import json
    import zipfile

    from algorithms.serialization import HEADER_NAME

    members = members or {}
    with zipfile.ZipFile(src) as archive, zipfile.ZipFile(dst, "w") as out:
        for item in archive.namelist():
            data = members.get(item, archive.read(item))
            if item == HEADER_NAME and edit_header is not None and item not in members:
                header = json.loads(data)
                edit_header(header)
                data = json.dumps(header)
            if data is not None:
                out.writestr(item, data)
    return dst


@pytest.fixture
def rewrite_model_file() -> Callable[..., object]:
    """``rewrite_model_file(src, dst, edit_header=None, members=None)``: a tampered copy of a model file.

    ``edit_header(header)`` edits the parsed ``header.json`` in place;
    ``members`` maps member names to new bytes (None: the member is dropped).
    Returns ``dst``.
    """
    return _rewrite_model_file


def pytest_collection_modifyitems(config, items):
    """Run the longest tests first (stable order otherwise), so that two workers finish together.

    With ``-n 2 --dist worksteal`` (pytest-xdist, the README's test command) a worker that runs
    out of tests takes queued ones from the other; started first, the few tests of several
    minutes (the learning tests, then the other ``slow`` ones) overlap the many short ones
    instead of trailing them on one worker while the other idles. Measured on 2 cores
    with collection order: 35.8 min of wall time for 45 min of CPU, one worker idle for the
    last ~15 min.
    """

    def rank(item) -> int:
        if item.path.name == "test_learning_surveillance.py" and item.get_closest_marker("slow"):
            return 0
        return 1 if item.get_closest_marker("slow") else 2

    items.sort(key=rank)
