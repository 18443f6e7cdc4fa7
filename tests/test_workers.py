"""catpose.workers: tasks run in spawned worker processes, in order, errors carried back."""

import os

import pytest
import torch
from worker_doubles import CentroidEstimator, die, missing, pause, threads_and_pid

from catpose.errors import BackendError, ConfigError, DegenerateInputError, MissingFileError
from catpose.workers import EstimatorWorkers, run_timed


@pytest.fixture(scope="module")
def workers():
    estimators = {"double": CentroidEstimator(2.0), "half": CentroidEstimator(0.5)}
    with EstimatorWorkers(estimators, processes=2) as pool:
        yield pool, estimators


def test_every_task_comes_back_in_order_computed_by_both_workers(workers):
    """Each outcome is the estimator's own result on its task (the centroid by hand) in the
    order given, and both processes (neither of them this one) did some of the work."""
    pool, _ = workers
    generator = torch.Generator().manual_seed(0)
    clouds = [torch.rand(20 + i, 3, generator=generator, dtype=torch.float64) for i in range(12)]
    tasks = [{"observed": cloud, "seed": i} for i, cloud in enumerate(clouds)]
    for name, factor in (("double", 2.0), ("half", 0.5)):
        outcomes = pool.estimate(name, tasks)
        assert len(outcomes) == len(tasks)
        for i, (outcome, cloud) in enumerate(zip(outcomes, clouds, strict=True)):
            centroid = cloud.sum(0) / cloud.shape[0]
            assert outcome.error is None and outcome.seconds >= 0.0
            assert torch.allclose(outcome.value[0], centroid * factor + i, atol=1e-12)
    pids = {outcome.value[1] for outcome in pool.estimate("double", tasks)}
    pids |= {outcome.value for outcome in pool.map(pause, [{"seconds": 0.2}] * 4)}
    assert os.getpid() not in pids and len(pids) == 2


def test_workers_run_one_thread_each(workers):
    pool, _ = workers
    outcomes = pool.map(threads_and_pid, [{}] * 4)
    assert {o.value[:2] for o in outcomes} == {("1", 1)}
    assert os.getpid() not in {o.value[2] for o in outcomes}


def test_a_catpose_error_comes_back_as_the_tasks_outcome(workers):
    """The refused task carries its error, of its type and with its message (a file error
    with its path); the others are unaffected."""
    pool, _ = workers
    tasks = [{"observed": torch.ones(10, 3)}, {"observed": torch.ones(3, 3)}]
    good, bad = pool.estimate("double", tasks)
    assert good.error is None and torch.equal(good.value[0], torch.full((3,), 2.0))
    assert isinstance(bad.error, DegenerateInputError) and bad.value is None
    assert "only 3 valid points" in str(bad.error)
    (outcome,) = pool.map(missing, [{"path": "/nowhere/x.obj"}])
    assert isinstance(outcome.error, MissingFileError)
    assert outcome.error.path == "/nowhere/x.obj" and str(outcome.error) == "/nowhere/x.obj: gone"


def test_run_timed_catches_only_catpose_errors():
    estimator = CentroidEstimator(1.0)
    outcome = run_timed(estimator.estimate_points, {"observed": torch.ones(2, 3)})
    assert isinstance(outcome.error, DegenerateInputError)
    with pytest.raises(TypeError):
        run_timed(estimator.estimate_points, {"points": torch.ones(9, 3)})


def test_names_and_sizes_are_checked(workers):
    pool, estimators = workers
    assert pool.name_of(estimators["half"]) == "half"
    with pytest.raises(ConfigError, match="do not hold this estimator"):
        pool.name_of(CentroidEstimator(2.0))
    with pytest.raises(ConfigError, match="no estimator named 'third'.*double, half"):
        pool.estimate("third", [{"observed": torch.ones(9, 3)}])
    for bad in ({"processes": 0}, {"threads": 0}):
        with pytest.raises(ConfigError, match="at least 1"):
            EstimatorWorkers({"double": CentroidEstimator(2.0)}, **bad)
    with pytest.raises(ConfigError, match="at least one estimator"):
        EstimatorWorkers({})


def test_a_dead_worker_is_a_backend_error():
    with EstimatorWorkers({"double": CentroidEstimator(2.0)}, processes=1) as pool:
        payload = pool._payload
        assert os.path.isfile(payload)  # the estimators, read by each starting worker
        with pytest.raises(BackendError, match="worker process died"):
            pool.map(die, [{}])
    assert not os.path.exists(payload)  # removed when the workers stop


def test_an_unguarded_script_fails_with_a_message_instead_of_hanging(tmp_path):
    """A script that starts workers outside ``if __name__ == "__main__":`` is run again by
    each spawned worker, which then dies starting its own: the parent gets a BackendError
    naming the guard, within seconds, also with an estimator of megabytes (whose start data,
    sent through the spawn pipe, once blocked the parent for ever)."""
    import subprocess
    import sys
    from pathlib import Path

    support = Path(__file__).resolve().parent / "support"
    script = tmp_path / "unguarded.py"
    script.write_text(
        f"import sys\nsys.path.insert(0, {str(support)!r})\n"
        "from worker_doubles import CentroidEstimator, threads_and_pid\n"
        "from catpose.workers import EstimatorWorkers\n"
        "workers = EstimatorWorkers({'double': CentroidEstimator(2.0, 10**6)}, processes=1)\n"
        "print(workers.map(threads_and_pid, [{}]))\n"
    )
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120,
        env={**os.environ, "TMPDIR": str(temporary)},
    )  # fmt: skip
    assert done.returncode != 0
    assert "BackendError" in done.stderr and '__name__ == "__main__"' in done.stderr
    assert list(temporary.glob("catpose-workers-*")) == []  # neither process left its file
