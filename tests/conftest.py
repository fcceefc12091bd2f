import fcntl
import json
import os
import sys

# pytest-xdist workers share the cores: one BLAS thread each, or numpy / scikit-learn oversubscribe them (set before
# numpy loads its BLAS; xdist names the worker count in the environment before it imports this file)
if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    _threads = str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, _threads)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp"))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def pytest_configure(config):
    """One content cache (remeshes, rest drapes: sim.content_cache) for the whole session, fresh each time and
    shared by the xdist workers (they inherit the controller's environment): the tests never read or fill the
    user's ~/.cache/clothgen, and a run here costs what it costs on a clean CI machine."""
    if os.environ.get("CLOTHGEN_CACHE_DIR") or hasattr(config, "workerinput"):
        return
    import tempfile

    config._clothgen_cache = tempfile.TemporaryDirectory(prefix="clothgen-test-cache-")
    os.environ["CLOTHGEN_CACHE_DIR"] = config._clothgen_cache.name


def pytest_unconfigure(config):
    if hasattr(config, "_clothgen_cache"):
        os.environ.pop("CLOTHGEN_CACHE_DIR", None)
        config._clothgen_cache.cleanup()


# The settings of every CPU dataset run in the tests: a 5 cm preview remesh of the shirt (~370 vertices), 10
# substeps, short caps, batches of 2. One run with them (`preview_run`, 4 poses) is the reference the resume, the
# shards, the disk-full retry, Ray and the imported character are compared with, bit for bit where the CPU allows.
# the tests' authored garment: the default shirt remeshed at 5 cm (366 vertices), previewed as it is (a preview
# remeshes only a finer garment), so every CPU run simulates the mesh it delivers
TEST_GARMENT = os.path.join(os.path.dirname(__file__), "data", "shirt_5cm.obj")
FAST_DATASET = [f"garment.path='{TEST_GARMENT}'", "garment.preview_edge_cm=5.0", "poses.preview_count=4",
                "run.batch_size=2", "run.workers=1",
                "settle.substeps=10", "settle.max_frames=150", "settle.transition_s=0.2", "drape.max_frames=250",
                "drape.substeps=10",
                "run.device='cpu'", "run.mode='preview'", "stability.retries=0"]


def fast_dataset_config(out_dir, name="dataset", extra=()):
    from pipeline.config import load_config

    return load_config("configs/tshirt.toml", FAST_DATASET + [f"output.dir='{out_dir}'", f"output.name='{name}'",
                                                               *extra])


def shared_result(tmp_path_factory, worker_id: str, name: str, make):
    """`make(folder) -> JSON-able` run once per test session, whatever the number of pytest-xdist workers: the
    first worker to ask makes it in a folder they all see (under a file lock), the others wait and read it."""
    root = tmp_path_factory.getbasetemp()
    if worker_id != "master":  # xdist: every worker's basetemp is a sibling under this session's own folder
        root = root.parent
    folder, done = root / f"shared-{name}", root / f"shared-{name}.json"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            folder.mkdir(exist_ok=True)
            done.write_text(json.dumps(make(folder), default=str))
    return folder, json.loads(done.read_text())


@pytest.fixture(scope="session")
def worker_id(request):
    """pytest-xdist's worker name ("gw0", ...), or "master" in a single process (as xdist's own fixture says it;
    defined here too so that the suite runs without xdist)."""
    workerinput = getattr(request.config, "workerinput", None)
    return workerinput["workerid"] if workerinput else "master"


@pytest.fixture(scope="session")
def preview_run(tmp_path_factory, worker_id):
    """(folder, summary) of one CPU dataset run with FAST_DATASET: dataset.h5 + dataset.usdc, 4 poses in 2 batches."""
    def make(folder):
        import pipeline.dataset.run as dataset

        return dataset.run_dataset(fast_dataset_config(folder), show_progress=False)

    return shared_result(tmp_path_factory, worker_id, "preview-run", make)


@pytest.fixture(scope="session")
def character():
    from sim.character import Character

    return Character()


@pytest.fixture(scope="session")
def shirt():
    from sim.garment import load_garment

    return load_garment()


@pytest.fixture(scope="session")
def coarse_shirt(shirt):
    """A ~500-vertex remesh: big enough to be a shirt, small enough for CPU tests."""
    from sim.garment import remesh_isotropic

    return remesh_isotropic(shirt, 4.0)


@pytest.fixture(scope="session")
def tiny(shirt, character):
    """A 5 cm remesh (~370 vertices), already draped on the bind pose (poses start from a rest drape, as in a
    dataset, whose drape damps at one rate throughout): the stability and coarse-to-fine tests' garment, at their
    FAST settle settings."""
    from sim.garment import remesh_isotropic
    from sim.scene import ClothMaterial, ContactSettings
    from sim.settle import BatchSettler, SettleSettings

    g = remesh_isotropic(shirt, 5.0)
    drape = BatchSettler(g.vertices, g.faces, character, 1, ClothMaterial(), ContactSettings(),
                         SettleSettings(substeps=10, iterations=3, max_frames=200, transition_s=0.0,
                                        hold_damping_rate=SettleSettings.damping_rate), "cpu")
    g.rest = drape.run(g.vertices, character.bind_rotations[None]).positions[0]
    return g


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
